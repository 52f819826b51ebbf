"""Runs that differ only in runtime values share one traced and compiled solve; runs that
differ only in their outputs share one traced integration; a run's outputs share the field's
traced accelerations.

Counted, not timed: `simulate_system` is called once per trace of `_solve`, the vector field
once per trace of the jitted field, and `integrate`'s and `accelerations`' bodies once per
trace of theirs. Each counted function is jitted afresh here, so that the count does not
depend on what other tests traced before in this process: equinox keys its compile cache on
the function object, so each is wrapped in a new function before it is jitted.
"""

import importlib

import equinox as eqx
import numpy as np

import twfbip_jax as tj

simulate_module = importlib.import_module("twfbip_jax.integration.simulate")
dynamics_module = importlib.import_module("twfbip_jax.eom.dynamics")


def fresh_jit(fun):
    return eqx.filter_jit(lambda *args, **kwargs: fun(*args, **kwargs))


def test_tolerances_share_one_solve_and_the_field_is_traced_once(monkeypatch):
    traces = {"solve": 0, "field": 0}
    solve, field = simulate_module.simulate_system, simulate_module.vector_field

    def counted_solve(*args, **kwargs):
        traces["solve"] += 1
        return solve(*args, **kwargs)

    def counted_field(*args, **kwargs):
        traces["field"] += 1
        return field(*args, **kwargs)

    monkeypatch.setattr(simulate_module, "simulate_system", counted_solve)
    monkeypatch.setattr(simulate_module, "vector_field", counted_field)
    monkeypatch.setattr(simulate_module, "_solve", fresh_jit(simulate_module._solve.__wrapped__))
    monkeypatch.setattr(simulate_module, "_traced_field", fresh_jit(simulate_module._field))
    p = tj.Params.paper(1)
    model = tj.Model(rig=tj.Clamped())

    def run(rtol, atol):
        sim = tj.simulate(p, tj.LinearChirp(1.0, 5.0, 50.0, 0.0123), None, model=model, t1=0.0123, n_samples=7,
                          options=tj.SolverOptions(rtol=rtol, atol=atol), fields=("tip_deflection",))
        return np.asarray(sim.tip_deflection), int(sim.n_steps)

    loose, loose_steps = run(1e-5, 1e-9)
    tight, tight_steps = run(1e-11, 1e-15)
    assert traces == {"solve": 1, "field": 1}, traces
    # The tolerances still reach the step-size controller at runtime.
    assert tight_steps > loose_steps
    assert np.max(np.abs(tight)) > 0 and not np.array_equal(loose, tight)


def test_outputs_share_the_integration_and_the_fields_accelerations(monkeypatch):
    traces = {"integrate": 0, "accelerations": 0}

    def counted(name, fun):
        def wrapper(*args, **kwargs):
            traces[name] += 1
            return fun(*args, **kwargs)

        return fresh_jit(wrapper)

    accelerations = counted("accelerations", dynamics_module.accelerations.__wrapped__)
    monkeypatch.setattr(simulate_module, "integrate", counted("integrate", simulate_module.integrate.__wrapped__))
    monkeypatch.setattr(simulate_module, "accelerations", accelerations)  # the outputs'
    monkeypatch.setattr(dynamics_module, "accelerations", accelerations)  # the vector field's
    monkeypatch.setattr(simulate_module, "_solve", fresh_jit(simulate_module._solve.__wrapped__))
    monkeypatch.setattr(simulate_module, "_traced_field", fresh_jit(simulate_module._field))
    p = tj.Params.paper(1)
    # Two programs (other outputs), one integration; the second's lateral force and motor
    # current are accelerations at the samples, traced as the field traced them.
    tip, forces = (tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), t1=0.01, n_samples=5, fields=fields)
                   for fields in (("tip_deflection",), ("lateral_force", "motor_current")))
    assert traces == {"integrate": 1, "accelerations": 1}, traces
    np.testing.assert_array_equal(np.asarray(tip.q), np.asarray(forces.q))
    assert np.all(np.isfinite(np.asarray(forces.lateral_force))) and np.max(np.abs(np.asarray(forces.motor_current))) > 0
