"""Residual analysis as MATLAB's `resid`: are the residuals white and independent of the inputs?

For each output of each log, the residual `e = y - y_hat` (measured minus simulated,
missing samples left out) is de-meaned and tested two ways (the level below):

- whiteness: the normalised autocorrelation `rho_ee(k)`, `k = 0..M`, with the band
  `+- z / sqrt(N)`, and the Ljung-Box statistic `Q = N (N + 2) sum_k rho_ee(k)^2 / (N - k)`
  against the chi-squared quantile with `M` degrees of freedom;
- independence of each input `u` that varies: the normalised cross-correlation
  `rho_eu(tau) = sum_t e(t + tau) u(t) / sqrt(sum e^2 sum u^2)`, `tau = -M..M`
  (positive lags: the input leads), with the band `+- z sqrt(P / N)`,
  `P = sum_|k|<=M rho_ee(k) rho_uu(k)` (Ljung, *System Identification*, 1999, sec. 16.6:
  the variance of `rho_eu` when `e` and `u` are independent, as `resid` draws it;
  `rho_ee` Bartlett-tapered here, so that a white residual gives `P` near 1 without
  the noise of 2M sample correlations), and the joint statistic of all `2M + 1` lags,
  `S = |proj_U e|^2 / sigma_e^2` with `U` the lagged input (`U[t, i] = u(t - tau_i)`):
  chi-squared with `rank U` degrees of freedom when `e` is white and independent of
  `u`. A smooth input makes neighbouring lags nearly equal, so counting lags outside
  the band would overstate the evidence; `S` counts each direction once. (It assumes
  a white `e`; when `e` is not, the whiteness test has failed already.)

A column whose logged signal and residual both lie below its noise floor (a
symmetric run's heading, numerically zero) carries no information and is not tested.
A column whose residual is at its floor (RMS within `AT_RESOLUTION` of it: the
quantisation's `q / sqrt(12)` of an undithered ADC, or the solver's error) is tested but
not counted in the verdict: its residual is then the rounding's (or the solver's) error, a
function of the signal and not white noise (a strain gauge quantised at over 20 noise sigmas
fails whiteness with a right model, `benchmarks/delay_search.py --quantum 1e-7`), and
missed dynamics would raise its RMS above the floor.
After a robust loss the tests see each residual clipped at `ROBUST_CLIP` robust sigmas
about its median. The tests' null distributions rest on sums over many comparable
samples, and a few spikes of tens of sigmas, which the loss has down-weighted, carry
most of a residual's energy and would decide them alone: on a clamped log with 0.5 %
spikes of 10-40 sigma the Huber fit's estimates were within 2 standard errors, yet the
laser's residual failed independence of the chirp (statistic 125 against 77). A
clipped white residual is still white (clipping acts sample by sample), so the level
holds; a residual that misses dynamics is barely changed.
When a test fails, or even when none does, `sysid.results.diagnosis` measures which
term of a sensor chain (offset, gain, delay, drift, spikes) would explain the
residual; each it finds is a line naming the `--free` term (or `--loss`) that fixes
it, and makes the fit inadequate (an offset leaves the de-meaned residual white).

The model is judged adequate when every test passes and no sensor defect is found. A model that misses dynamics
leaves them in the residual: coloured, and correlated with the input that drives them.
The level `CONFIDENCE` (99 %) is the verdict's: with `m` outputs and `k` varying inputs
there are `T = m (k + 1)` tests, each taken at `0.99^(1/T)` (Sidak's correction), so a
right model passes all of them together at least 99 % of the time (exactly, were the tests
independent; one residual's tests against related inputs are not). At 99 % per test, as MATLAB's
`resid` draws each plot, a balancing log's 50 tests (10 outputs, 4 inputs) failed a right
model in 14 of 60 replicate logs; the bands in the JSON and the plots
stay `resid`'s per-lag 99 %. Missing samples are set to zero after de-meaning (they add
nothing to the sums) and `N` counts the measured ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import statistics

import numpy as np
from jaxtyping import Float

from sysid.results.diagnosis import MAD_TO_SIGMA, Diagnosis, diagnose_logs

MAX_LAG = 25  # MATLAB resid's default
ROBUST_CLIP = 3.0  # robust sigmas at which a robust fit's residual is clipped for the tests
CONFIDENCE = 0.99
Z = statistics.NormalDist().inv_cdf(0.5 + CONFIDENCE / 2)  # 2.576
# A residual RMS within this factor of the noise floor is the floor's error (rounding, the
# solver's): missed dynamics of up to 0.46 floor RMS (0.13 of an ADC's step) would hide in it.
AT_RESOLUTION = 1.1
RANK_TOL = 1e-10  # relative eigenvalue of the lagged inputs' Gram matrix below which a direction is not tested


def _chi2_quantile(dof: int, confidence: float = CONFIDENCE) -> float:
    """The chi-square quantile at `confidence` with `dof` degrees of freedom: a test's threshold."""
    # scipy.special, not scipy.stats: the latter's import is seconds of every fit's start.
    from scipy.special import chdtri

    return float(chdtri(dof, 1 - confidence))


def test_confidence(n_tests: int, confidence: float = CONFIDENCE) -> float:
    """The level of each of `n_tests` independent tests that a right model passes together with
    probability `confidence` (Sidak's: `confidence ** (1 / n_tests)`)."""
    return float(confidence ** (1.0 / max(n_tests, 1)))


@dataclass(frozen=True)
class CorrelationTest:
    """Correlations at `lags` with their band, the joint statistic and its threshold."""

    lags: Float[np.ndarray, " L"]
    values: Float[np.ndarray, " L"]
    band: float
    statistic: float
    threshold: float
    dof: int

    @property
    def passed(self) -> bool:
        return bool(self.statistic <= self.threshold)

    @property
    def outside(self) -> int:
        """Lags (other than 0 for an autocorrelation) whose value leaves the band."""
        off = np.abs(self.values) > self.band
        return int(np.sum(off & (self.lags != 0))) if self.lags[0] == 0 else int(np.sum(off))

    def to_json(self, verdict: str) -> dict:
        return {
            "lags": self.lags.astype(int).tolist(), "values": self.values.tolist(), "band": self.band,
            "outside_band": self.outside, "statistic": self.statistic, "threshold": self.threshold,
            "dof": self.dof, verdict: self.passed,
        }


@dataclass(frozen=True)
class OutputResiduals:
    """The tests of one output of one log."""

    log: str
    output: str
    n_samples: int
    autocorrelation: CorrelationTest
    cross: dict[str, CorrelationTest] = field(default_factory=dict)
    #: The residual is at the column's noise floor: tested, not counted in the verdict.
    at_resolution: bool = False

    @property
    def white(self) -> bool:
        return self.autocorrelation.passed

    @property
    def independent(self) -> bool:
        return all(c.passed for c in self.cross.values())

    def problems(self) -> list[str]:
        a = self.autocorrelation
        found = []
        if self.at_resolution:
            return found
        if not a.passed:
            found.append(f"{self.output} in {self.log} is not white (Ljung-Box Q = {a.statistic:.4g} > "
                         f"{a.threshold:.4g}, {a.outside} of {MAX_LAG} lags outside the band)")
        for name, c in self.cross.items():
            if not c.passed:
                found.append(f"{self.output} in {self.log} correlates with input {name} "
                             f"(S = {c.statistic:.4g} > {c.threshold:.4g})")
        return found


@dataclass(frozen=True)
class ResidualAnalysis:
    """Every output's tests; `adequate` when all pass, `reason` says which did not."""

    outputs: list[OutputResiduals]
    max_lag: int = MAX_LAG
    #: Sensor defects that would explain the residuals (`sysid.results.diagnosis`).
    diagnoses: list[Diagnosis] = field(default_factory=list)
    #: `(log, output)` of the columns below their noise floor, not tested.
    below_floor: list[tuple[str, str]] = field(default_factory=list)
    #: How many tests `CONFIDENCE` holds for together (`analyse_logs`); 1: each test at it.
    n_tests: int = 1

    @property
    def each_confidence(self) -> float:
        """The level of each test (`test_confidence`)."""
        return test_confidence(self.n_tests)

    @property
    def counted(self) -> list[OutputResiduals]:
        """The outputs the verdict counts: those whose residual is above their noise floor."""
        return [o for o in self.outputs if not o.at_resolution]

    @property
    def passed(self) -> bool:
        """Whether every counted whiteness and independence test passed."""
        return all(o.white and o.independent for o in self.counted)

    @property
    def adequate(self) -> bool:
        return self.passed and not self.diagnoses

    @property
    def reason(self) -> str:
        return "; ".join([p for o in self.outputs for p in o.problems()] + [d.message for d in self.diagnoses])

    @property
    def summary(self) -> str:
        """One short line: white and independent of the inputs, or which outputs are not (the
        statistics of each test are in `to_json`, and all of them in `reason`), and which sensor
        term would explain it (`diagnosis`)."""
        level = (f"at {100 * CONFIDENCE:g} % for its {self.n_tests} tests together, {self.max_lag} lags"
                 if self.n_tests > 1 else f"at {100 * CONFIDENCE:g} %, {self.max_lag} lags")
        several = len({o.log for o in self.outputs}) > 1
        label = lambda o: f"{o.output} ({o.log})" if several else o.output  # noqa: E731
        rounded = [label(o) for o in self.outputs if o.at_resolution and not (o.white and o.independent)]
        aside = (f"; {_few(rounded)} at the noise floor (residual RMS within {100 * (AT_RESOLUTION - 1):.0f} % "
                 "of the quantisation's or the solver's): their rounding error is not white and is not counted"
                 if rounded else "")
        if self.adequate:
            return (f"residual analysis: white and independent of the inputs ({level}): no sign of missed "
                    f"dynamics{aside}")
        coloured = [label(o) for o in self.counted if not o.white]
        correlated = [label(o) for o in self.counted if not o.independent]
        parts = [f"{_few(coloured)} not white" if coloured else "",
                 f"{_few(correlated)} correlated with an input" if correlated else ""]
        tests = "; ".join(p for p in parts if p)
        if self.diagnoses:
            # One line: the first cause in full, the count of the others (all are in the JSON).
            causes = self.diagnoses[0].message
            if len(self.diagnoses) > 1:
                causes += f" (and {len(self.diagnoses) - 1} more in the JSON's residual_analysis)"
            head = f"FAILED ({level}): {tests} of {len(self.outputs)} outputs" if tests else f"a sensor defect ({level})"
            return f"residual analysis: {head}; the measurement model would explain it: {causes}"
        return (f"residual analysis: FAILED ({level}): {tests} of {len(self.outputs)} "
                "outputs: the model misses dynamics (or the noise is coloured); the statistics are in the JSON's "
                "residual_analysis")

    def to_json(self) -> dict:
        return {
            "residual_analysis": {
                "max_lag": self.max_lag, "confidence": CONFIDENCE, "tests": self.n_tests,
                "test_confidence": self.each_confidence,
                "white": all(o.white for o in self.counted),
                "independent": all(o.independent for o in self.counted),
                "summary": self.summary,
                "diagnosis": [d.to_json() for d in self.diagnoses],
                "below_noise_floor": [{"log": log, "output": name} for log, name in self.below_floor],
                "outputs": [
                    {"log": o.log, "output": o.output, "n_samples": o.n_samples, "at_resolution": o.at_resolution,
                     "autocorrelation": o.autocorrelation.to_json("white"),
                     "cross_correlation": {k: c.to_json("independent") for k, c in o.cross.items()}}
                    for o in self.outputs
                ],
            },
            "adequate": self.adequate,
            "adequate_reason": None if self.adequate else self.reason,
        }


def _few(names: list[str], shown: int = 4) -> str:
    """`a, b, c, d and 3 more`: a list short enough for one line."""
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def _centred(x: Float[np.ndarray, " K"]) -> tuple[Float[np.ndarray, " K"], int]:
    ok = np.isfinite(x)
    return np.where(ok, x - np.mean(x[ok]), 0.0), int(np.sum(ok))


def _correlation(a, b, lags) -> Float[np.ndarray, " L"]:
    """`sum_t a(t + tau) b(t) / sqrt(sum a^2 sum b^2)` for each lag `tau`."""
    K = a.shape[0]
    denom = np.sqrt(np.sum(a**2) * np.sum(b**2))
    out = np.empty(len(lags))
    for i, tau in enumerate(lags):
        out[i] = np.dot(a[tau:], b[: K - tau]) if tau >= 0 else np.dot(a[: K + tau], b[-tau:])
    return out / denom


def autocorrelation_test(e: Float[np.ndarray, " K"], max_lag: int = MAX_LAG,
                         confidence: float = CONFIDENCE) -> CorrelationTest:
    """Whiteness of one residual (NaN for a missing sample), its threshold at `confidence`."""
    e, N = _centred(e)
    lags = np.arange(max_lag + 1)
    rho = _correlation(e, e, lags)
    k = lags[1:]
    Q = float(N * (N + 2) * np.sum(rho[1:] ** 2 / (N - k)))
    return CorrelationTest(lags, rho, Z / np.sqrt(N), Q, _chi2_quantile(max_lag, confidence), max_lag)


def cross_correlation_test(
    e: Float[np.ndarray, " K"], u: Float[np.ndarray, " K"], max_lag: int = MAX_LAG, confidence: float = CONFIDENCE,
) -> CorrelationTest:
    """Independence of one residual from one input (the input must vary), its threshold at `confidence`."""
    mask = np.isfinite(e)
    e, N = _centred(e)
    u = np.where(mask, u - np.mean(u[mask]), 0.0)
    lags = np.arange(-max_lag, max_lag + 1)
    rho = _correlation(e, u, lags)
    # The band's P, with rho_ee Bartlett-tapered: the truncated sample autocorrelation is
    # noisy (about 1/sqrt(N) per lag), and 2M of them would make P noisy too.
    rho_ee = _correlation(e, e, lags) * (1 - np.abs(lags) / (max_lag + 1))
    rho_uu = _correlation(u, u, lags)
    P = float(np.dot(rho_ee, rho_uu))
    # The joint test regresses e on the lagged inputs U[t, i] = u(t - tau_i): for a white
    # e independent of u, |proj_U e|^2 / sigma^2 is chi-squared with rank(U) degrees of
    # freedom, whatever the colour of u (a smooth u makes neighbouring lags nearly
    # collinear; the orthonormal basis of U's columns counts each direction once).
    K = e.shape[0]
    U = np.zeros((K, lags.size))
    for i, tau in enumerate(lags):
        if tau >= 0:
            U[tau:, i] = u[: K - tau]
        else:
            U[:K + tau, i] = u[-tau:]
    U[~mask] = 0.0
    # |proj_U e|^2 = b^T G^+ b with G = U^T U, b = U^T e: a (2M+1)-square eigenproblem
    # instead of an SVD of the K x (2M+1) matrix.
    w, V = np.linalg.eigh(U.T @ U)
    keep = w > RANK_TOL * w[-1]
    b = V[:, keep].T @ (U.T @ e)
    S = float(np.sum(b**2 / w[keep]) / (np.sum(e**2) / N))
    dof = int(np.sum(keep))
    return CorrelationTest(lags, rho, Z * np.sqrt(max(P, 0.0) / N), S, _chi2_quantile(dof, confidence), dof)


def varying(inputs: Mapping[str, Float[np.ndarray, " K"]], residual: Float[np.ndarray, " K"]) -> list[str]:
    """The inputs that vary over the residual's measured samples (a constant one carries no information)."""
    ok = np.isfinite(residual)
    return [name for name, u in inputs.items() if np.ptp(u[ok]) > 0]


def analyse_output(
    log: str, output: str, residual: Float[np.ndarray, " K"], inputs: Mapping[str, Float[np.ndarray, " K"]],
    max_lag: int = MAX_LAG, floor: float = 0.0, confidence: float = CONFIDENCE,
) -> OutputResiduals:
    """Both tests for one output, each at `confidence`; inputs that stay constant carry no
    information and are skipped. `floor`: the column's noise floor, which marks a residual at
    it (`at_resolution`)."""
    cross = {name: cross_correlation_test(residual, inputs[name], max_lag, confidence)
             for name in varying(inputs, residual)}
    ok = np.isfinite(residual)
    N = int(np.sum(ok))
    at_floor = bool(floor > 0 and np.sqrt(np.mean(residual[ok] ** 2)) <= AT_RESOLUTION * floor)
    return OutputResiduals(log, output, N, autocorrelation_test(residual, max_lag, confidence), cross, at_floor)


def log_inputs(log) -> dict[str, Float[np.ndarray, " K"]]:
    """A log's input columns by name (`V1, V2`, and `Va1, Va2` when logged)."""
    inputs = {"V1": log.piezo[:, 0], "V2": log.piezo[:, 1]}
    if log.motor is not None:
        inputs.update(Va1=log.motor[:, 0], Va2=log.motor[:, 1])
    return inputs


def below_floor(measured: Float[np.ndarray, " K"], residual: Float[np.ndarray, " K"], floor: float) -> bool:
    """Whether a column's signal (its spread) and its residual (RMS) are both below its noise floor."""
    ok = np.isfinite(residual)
    return bool(np.std(measured[ok]) <= floor and np.sqrt(np.mean(residual[ok] ** 2)) <= floor)


def clipped(residual: Float[np.ndarray, " K"], floor: float = 0.0) -> Float[np.ndarray, " K"]:
    """`residual` clipped at `ROBUST_CLIP` robust sigmas (1.4826 MAD, at least `floor`) about
    its median; missing samples (NaN) stay missing."""
    ok = np.isfinite(residual)
    if not np.any(ok):
        return residual
    centre = float(np.median(residual[ok]))
    sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(residual[ok] - centre))), floor)
    if not sigma > 0:
        return residual
    return np.where(ok, np.clip(residual, centre - ROBUST_CLIP * sigma, centre + ROBUST_CLIP * sigma), np.nan)


def analyse_logs(
    logs: Sequence, simulated: Sequence[Float[np.ndarray, "K m"]], max_lag: int = MAX_LAG,
    floors: Sequence[Mapping[str, float]] | None = None, free: Sequence[str] = (), robust: bool = False,
) -> ResidualAnalysis:
    """The analysis of logs against their simulated outputs (columns in each log's output order).

    `floors`: per log, each output's noise floor (`sysid.problem.noise.resolution`); a
    column below it is not tested, one whose residual is at it is not counted. `free`: the measurement terms the fit had free, which
    the diagnoses do not suggest again; `robust`: the fit used a robust loss (spikes are
    not diagnosed, and the tests see the residuals `clipped`).
    """
    tested, skipped = [], []
    for k, (log, sim) in enumerate(zip(logs, simulated)):
        inputs = log_inputs(log)
        for j, name in enumerate(log.output_names):
            residual = log.outputs[name] - np.asarray(sim)[:, j]
            if floors is not None and below_floor(log.outputs[name], residual, floors[k].get(name, 0.0)):
                skipped.append((log.name, name))
                continue
            floor = floors[k].get(name, 0.0) if floors is not None else 0.0
            if robust:
                residual = clipped(residual, floor)
            tested.append((log.name, name, residual, inputs, floor))
    # Every output's whiteness and each varying input's independence: the verdict's level
    # holds for all of them together.
    n_tests = sum(1 + len(varying(inputs, residual)) for _, _, residual, inputs, _ in tested)
    each = test_confidence(n_tests)
    outputs = [analyse_output(log, name, residual, inputs, max_lag, floor, each)
               for log, name, residual, inputs, floor in tested]
    diagnoses = diagnose_logs(logs, simulated, floors, free, robust)
    return ResidualAnalysis(outputs, max_lag, diagnoses, skipped, max(n_tests, 1))
