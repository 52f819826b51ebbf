"""Multiple shooting: segments, start states from data, continuity defects and the block-eliminated LM step."""
