"""The servo: one step of controller + safety (``step``), its compiled kernel (``kernel``),
the real-time pacer (``pacer``) and one trial on any device (``trial``).

Loads no simulator code: the hardware loop is this package plus ``devices/``.
"""
