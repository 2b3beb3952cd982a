"""The simulated participant and the study simulator.

Modules: ``participant`` (the simulated person: parameters and per-trial plan),
``kernels`` (compiled sensor, plant, participant and step loop), ``batch`` (many trials
as one batch), ``study`` (a whole simulated study to files), ``preview`` (one simulated
trial played back in the participant window).
"""
