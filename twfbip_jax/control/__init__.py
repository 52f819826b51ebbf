"""Control: LQR design, controllability, tracking, gradient tuning, gains files and digital control."""
