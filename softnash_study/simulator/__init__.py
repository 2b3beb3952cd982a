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
#: estimate of the measured positions (before: the true velocity plus noise).
MODEL_REVISION = 2
