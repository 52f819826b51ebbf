"""The paper's section IV as scripts: frequency sweep, straight run, turn, and `reproduce`.

Each scenario module (`sweep`, `straight`, `turn`) exposes a function that runs
the scenario and writes its figures and CSV; `reproduce` runs them all and writes
`report.md` (`twfbip reproduce`). The studies (`convergence`, `basis_bias`,
`fit_benchmark`) run as `twfbip study NAME`. These modules import `twfbip_jax`
and `sysid`, never the reverse; their command lines live in `twfbip_cli`.
"""
