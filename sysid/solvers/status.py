"""Why a solver stopped: one enum for every solver, carried to the result and its file."""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Why the loop stopped (`RUNNING` while it goes on), with the message to say so.

    `message` fills in the tolerance, the step limit and the final Gauss-Newton step;
    `label` is the lower-case name a result file records (`"converged"`, `"stalled"`, ...).
    """

    def __new__(cls, value: int, template: str):
        member = int.__new__(cls, value)
        member._value_ = value
        member.template = template
        return member

    RUNNING = 0, "running"
    CONVERGED = 1, "converged: the Gauss-Newton step from the estimate is below {tol:g} standard errors"
    MAX_STEPS = 2, "max_steps = {max_steps} reached before converging"
    STALLED = 3, ("stalled: no step lowers the cost (damping at its limit) while the Gauss-Newton step is still "
                  "above {tol:g} standard errors")
    FAILED = 4, ("the simulation fails at the initial guess (non-finite outputs): check the inputs, the fixed "
                 "parameter values and the initial guess")

    @property
    def label(self) -> str:
        return self.name.lower()

    def message(self, *, tol: float, max_steps: int, distance: float) -> str:
        text = self.template.format(tol=tol, max_steps=max_steps)
        if self in (Status.MAX_STEPS, Status.STALLED):
            return text + f" (Gauss-Newton step {distance:.3g} standard errors)"
        if self is Status.CONVERGED:
            return text + f" ({distance:.2g})"
        return text
