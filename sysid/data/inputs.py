"""A log's input channels as signals: intersample behaviour per channel, and steps read amiss.

The signal class is the core's `twfbip_jax.inputs.signals.Sampled` (the same reader
`twfbip simulate` users get); this module only decides, per input channel
(`V1, V2, Va1, Va2`), how its samples are read between sample times, as MATLAB's
`iddata.InterSample`: `zoh`, `foh`, `pchip` or `spline`, or `auto` (the default: spline unless
the channel holds a step, `DEFAULT_INTERSAMPLE`). A channel whose
samples jump by far more than they typically change, and than they change just before and
after (a step, a PRBS level change), but which is read as a smooth kind is named by `step_warnings`: a
smooth reading puts the step's edge a fraction of a sample early or late and
rounds it, which biases what the fit sees of the fast dynamics.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import INPUT_CHANNELS, output_table
from twfbip_jax.inputs.signals import INTERSAMPLE, intersample_kind

#: `auto`, per channel from its samples: `spline` for a smooth input (a chirp, a motor law's
#: output), which the C2 spline reconstructs to h^4, and `pchip` for one with a step
#: (`largest_step`), where the spline would ring on either side of the jump and pchip does
#: not overshoot; `step_warnings` then suggests `zoh`. Not `zoh` by default: the samples
#: cannot say where between two of them an edge fell, and `zoh` puts it at the later one
#: (up to a sample late), pchip within the interval (half a sample off at worst;
#: docs/log_format.md has the measurements). pchip everywhere flattens every
#: extremum of a smooth input (its slopes are zero there): on a 2-60 Hz chirp logged at
#: 500 Hz with a tip accelerometer it biased the beam's piezo gain by 4.0 standard errors
#: (spline: 0.3), and by 0.5 at 1 kHz (spline: 0.1), over 40 noise draws each
#: (BENCHMARKS.md, "Intersample reading of a coarsely sampled chirp").
AUTO = "auto"
DEFAULT_INTERSAMPLE = AUTO
#: What a log's channel may be read as: the core's kinds and `auto`.
KINDS = INTERSAMPLE + (AUTO,)
#: A change between samples this many times the channel's median change is a step.
STEP_FACTOR = 10.0


def kind_name(kind: str) -> str:
    """A checked kind of a log's channel (`KINDS`; `linear` reads as `foh`); ValueError names the valid ones."""
    if kind == AUTO:
        return AUTO
    try:
        return intersample_kind(kind)
    except ValueError:
        raise ValueError(f"unknown intersample behaviour {kind!r}; expected one of {', '.join(KINDS)}") from None


def channel_kinds(intersample: Mapping[str, str], default: str = DEFAULT_INTERSAMPLE) -> dict[str, str]:
    """Each input channel's intersample behaviour as stated (`auto` unresolved); ValueError
    names a bad channel or kind."""
    unknown = [c for c in intersample if c not in INPUT_CHANNELS]
    if unknown:
        raise ValueError(
            f"intersample of unknown input channel(s) {', '.join(map(repr, unknown))}; expected among {', '.join(INPUT_CHANNELS)}"
        )
    kinds = {c: kind_name(default) for c in INPUT_CHANNELS}
    for channel, kind in intersample.items():
        try:
            kinds[channel] = kind_name(kind)
        except ValueError:
            raise ValueError(
                f"intersample {channel}={kind!r}: expected one of {', '.join(KINDS)}"
            ) from None
    return kinds


def logged_channels(piezo: Float[np.ndarray, "K 2"], motor: Float[np.ndarray, "K 2"] | None,
                    piezo_columns: tuple[str, ...] = ("V1", "V2")) -> dict[str, Float[np.ndarray, " K"]]:
    """Each logged input channel's samples by name: the piezo columns named (those a file has)
    and both motor columns when there are any."""
    channels = {c: piezo[:, j] for j, c in enumerate(("V1", "V2")) if c in piezo_columns}
    if motor is not None:
        channels.update({c: motor[:, j] for j, c in enumerate(("Va1", "Va2"))})
    return channels


def resolved_kinds(kinds: Mapping[str, str], channels: Mapping[str, Float[np.ndarray, " K"]]) -> dict[str, str]:
    """`kinds` with each `auto` channel read from its samples in `channels`: `pchip` where they
    hold a step (`largest_step`), `spline` elsewhere (and for a channel not logged)."""
    out = dict(kinds)
    for name, kind in kinds.items():
        if kind == AUTO:
            v = channels.get(name)
            out[name] = "pchip" if v is not None and largest_step(v) is not None else "spline"
    return out


#: Changes on each side of a candidate step that set its local scale: one, so that a
#: controller's output held over a few samples (steps between plateaus) still reads as steps.
NEIGHBOURS = 1


def largest_step(values: Float[np.ndarray, " K"]) -> tuple[int, float, float] | None:
    """`(k, jump, typical)` of the largest change `v_k+1 - v_k` when it is a step, None otherwise.

    A step is over `STEP_FACTOR` times both the median change and the changes just
    before and after it (`NEIGHBOURS` on each side): a smooth signal whose slope grows
    (a motor voltage ramping up as the robot leans) has its largest change among others
    nearly as large, where a step or a held level's change stands among small ones.
    """
    d = np.abs(np.diff(np.asarray(values, dtype=float)))
    if d.size == 0:
        return None
    k = int(np.argmax(d))
    # Rounding noise of a constant channel is no step.
    if d[k] <= 1e-9 * max(float(np.max(np.abs(values))), 1e-300):
        return None
    typical = float(np.median(d))
    around = np.concatenate([d[max(k - NEIGHBOURS, 0):k], d[k + 1:k + 1 + NEIGHBOURS]])
    local = float(np.max(around)) if around.size else 0.0
    return (k, float(d[k]), typical) if d[k] > STEP_FACTOR * max(typical, local) else None


def step_warnings(
    t: Float[np.ndarray, " K"], channels: Mapping[str, Float[np.ndarray, " K"]], kinds: Mapping[str, str],
) -> list[str]:
    """One line per channel read as `pchip`, `spline` or `foh` whose samples contain a step."""
    lines = []
    for name, v in channels.items():
        if kinds[name] == "zoh":
            continue
        step = largest_step(v)
        if step is None:
            continue
        k, jump, typical = step
        unit = output_table(1)[name].unit
        size = "a constant" if typical == 0 else f"{jump / typical:.3g} times its median change"
        lines.append(
            f"input {name} jumps by {jump:.4g} {unit} between t = {t[k]:.6g} and {t[k + 1]:.6g} s ({size}) "
            f"but is read as {kinds[name]}: if the rig held each sample (a step, a DAQ's output), read it as zoh "
            f"(intersample {name}=zoh)"
        )
    return lines
