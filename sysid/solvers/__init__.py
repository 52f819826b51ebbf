"""The optimisers: Levenberg-Marquardt, Adam, multi-start, their outputs and progress."""
