"""The simulated participant and the study simulator.

Modules: ``participant`` (the simulated person: parameters and per-trial plan),
``kernels`` (compiled sensor, plant, participant and step loop), ``batch`` (many trials
as one batch), ``study`` (a whole simulated study to files), ``preview`` (one simulated
trial played back in the participant window).
"""

#: The simulator's model revision: saved simulation results (``softnash power`` chunks,
#: ``softnash calibrate`` evaluations) are continued only by the same revision, so a
#: resume never mixes numbers of two models. Raise it whenever the simulated numbers for
#: the same protocol and seed change. 2: the velocity reading is the SDK's windowed
#: estimate of the measured positions (before: the true velocity plus noise). 3: the
#: simulated human's Riccati equations are solved by doubling (control/doubling.py): the
#: same gains to ~1e-12, so the samples of a protocol with an exact sensor differ in their
#: last digits (with the shipped sensor's quantisation, none changed in the checks run).
MODEL_REVISION = 3
