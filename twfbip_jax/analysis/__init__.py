"""Analysis: linearisation, natural frequencies and spectra."""
