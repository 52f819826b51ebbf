"""The paper's section IV as scripts: frequency sweep, straight run, turn, and `reproduce`.

Each scenario module (`sweep`, `straight`, `turn`) runs on its own
(`python -m experiments.sweep --out DIR`) and exposes a function that runs the
scenario and writes its figures and CSV; `reproduce` runs them all and writes
`report.md`. These scripts import `twfbip_jax`, never the reverse.
"""
