"""Whether a fitted model is adequate for its logs: a list of reasons it is not.

`adequate` is true when `adequacy` finds no reason. Each check is a function of
the `FitResult` returning reasons (strings); `CHECKS` lists them, so a further
test (the whiteness of the residuals, for one) is one more entry. A fit that is
inadequate is still a result: the command line warns and writes it.
"""

from __future__ import annotations

import math
from typing import Callable

#: Fit percent of an output below which the model does not follow it.
LOW_FIT_PERCENT = 70.0


def low_fit_percent(result) -> list[str]:
    """Outputs whose fit percent is below `LOW_FIT_PERCENT` (those at their noise floor carry
    no weight and are left out)."""
    floored = set()
    for log in result.extra.get("noise", []):
        floored |= {name for name, n in log.items() if n.get("at_floor")}
    reasons = []
    for name, fit in result.fit_percent.items():
        if name in floored or fit is None or (isinstance(fit, float) and math.isnan(fit)):
            continue
        if fit < LOW_FIT_PERCENT:
            reasons.append(f"fit of {name} is {fit:.1f} % (below {LOW_FIT_PERCENT:g} %): the model does not follow this output")
    return reasons


def residuals_not_white(result) -> list[str]:
    """The residual analysis (`residual_analysis.py`): residuals that are not white or that
    correlate with an input say the model misses dynamics; a sensor defect it diagnoses
    (`diagnosis.py`) says the measurement model does."""
    ra = result.extra.get("residual_analysis")
    if ra is None or (ra["white"] and ra["independent"] and not ra.get("diagnosis")):
        return []
    return [ra["summary"]]


#: Standard deviations of the chi-square statistic above its mean beyond which residuals
#: are too large for a given sigma: at 4, a right model with the right sigma trips it
#: about once in 30,000 outputs.
NOISE_TOLERANCE_SD = 4.0


def residuals_exceed_given_noise(result) -> list[str]:
    """Outputs with a given sigma whose residuals are larger than that noise: the standard
    errors come from the sigmas, so they would be too small (the model misses something,
    or the sigma is too small). Mean r^2 / sigma^2 of K samples of white noise is 1 with a
    standard deviation sqrt(2 / K)."""
    reasons = []
    for log in result.extra.get("noise", []):
        for name, n in log.items():
            if n.get("source") != "given" or "rms_ratio" not in n:
                continue
            limit = 1.0 + NOISE_TOLERANCE_SD * math.sqrt(2.0 / max(n.get("samples", 1), 1))
            if n["rms_ratio"] ** 2 > limit:
                reasons.append(f"residuals of {name} are {n['rms_ratio']:.3g} times its given noise sigma "
                               f"({n['sigma']:.3g} {n['unit']}): the standard errors, computed from that sigma, "
                               "are too small (the model misses dynamics, or the sigma is too small)")
    return reasons


CHECKS: list[Callable] = [low_fit_percent, residuals_not_white, residuals_exceed_given_noise]


def adequacy(result, checks: list[Callable] | None = None) -> dict:
    """`{"adequate": bool, "reasons": [...]}` from every check."""
    reasons = [reason for check in (CHECKS if checks is None else checks) for reason in check(result)]
    return {"adequate": not reasons, "reasons": reasons}
