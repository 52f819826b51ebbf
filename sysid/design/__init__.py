"""Experiment design: the input that makes the next test log informative.

    s = setup(Model(rig=Clamped()), 2, "zeta,gamma", ("w1_tip", "w2_tip"),
              {"w1_tip": 2e-6, "w2_tip": 2e-6}, duration=4.0, rate=1000.0, limits={"V1": 100.0, "V2": 100.0})
    result = design(s, "D", starts=4)
    result.u                          # (channels, samples): play them held (zoh) at the DAQ rate
    result.design.stderr, result.chirp.stderr   # what the fit will report, design vs baseline chirp

`setup(..., scenario="balance")` designs the motor dither of the balancing robot
instead (the LQR in the loop; docs/design.md).

`family`: the clipped multisine and the baseline chirp; `information`: the fit's Fisher
information for a log not yet taken; `optimise`: criteria and the optimiser. The
command line is `twfbip design` (`twfbip_cli.design`).
"""

from sysid.design.family import Band, Multisine, chirp, modal_band, tones
from sysid.design.information import (
    DesignError,
    DesignSetup,
    Prediction,
    PulseResponses,
    exact_information,
    pulse_responses,
    setup,
)
from sysid.design.optimise import CRITERIA, DesignResult, criterion, design, relative_stderr

__all__ = [
    "Band", "Multisine", "chirp", "modal_band", "tones",
    "DesignError", "DesignSetup", "Prediction", "PulseResponses", "exact_information", "pulse_responses", "setup",
    "CRITERIA", "DesignResult", "criterion", "design", "relative_stderr",
]
