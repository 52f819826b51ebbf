"""`vmap` against a Python loop, chunked batches, and gradients against finite differences."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj

KW = dict(t1=2.0, n_samples=101, options=tj.SolverOptions(rtol=1e-10, atol=1e-12))  # same static structure as conftest's runs
TIP = ("tip_deflection",)


def test_vmap_and_batch_equal_python_loop(paper2):
    K_t = np.array([0.01, 0.02, 0.05])
    scale = np.array([0.5, 1.0, 2.0])
    singles = [paper2.replace(K_t=float(k), zeta=np.asarray(paper2.zeta) * c) for k, c in zip(K_t, scale)]
    batched = tj.stack_params(singles)
    piezo, motor = tj.Step(1.0), tj.PaperLaw()
    # The batched runs compute only the deflections they are compared on (fewer fields
    # compile faster); the single runs all of them.
    vm = jax.vmap(lambda p: tj.simulate(p, piezo, motor, check=False, fields=TIP, **KW))(batched)
    chunked = tj.simulate_batch(batched, piezo, motor, chunk_size=2, fields=TIP, **KW)
    for i in range(3):
        ref = tj.simulate(singles[i], piezo, motor, **KW)
        for got in (vm, chunked):
            np.testing.assert_allclose(got.q[i], ref.q, rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(got.tip_deflection[i], ref.tip_deflection, rtol=1e-9, atol=1e-16)
    # The runs differ: the batch axis is not broadcasting one run.
    assert np.max(np.abs(np.asarray(vm.tip_deflection[0] - vm.tip_deflection[2]))) > 1e-7


def test_gradients_match_finite_differences(paper2):
    """d(loss)/d(zeta, gamma, K_t) by reverse mode through diffrax vs central differences."""
    piezo, motor = tj.Step([1.0, 0.8]), tj.PaperLaw()
    kw = dict(t1=1.0, n_samples=21, options=tj.SolverOptions(rtol=1e-11, atol=1e-13))

    def loss(theta):
        zeta, gamma, K_t = theta
        p = eqx.tree_at(lambda q: (q.zeta, q.gamma, q.K_t), paper2, (zeta, gamma, K_t))
        s = tj.simulate(p, piezo, motor, fields=TIP, **kw)
        # metres and radians scaled to O(1)
        return jnp.sum((s.tip_deflection / 1e-5) ** 2) + jnp.sum((s.q[:, 3:5] / 1e-4) ** 2) + jnp.sum((s.q[:, 0] / 1e-6) ** 2)

    theta0 = (paper2.zeta, paper2.gamma, paper2.K_t)
    grad = jax.jit(jax.grad(loss))(theta0)
    loss_jit = jax.jit(loss)
    flat0, unravel = jax.flatten_util.ravel_pytree(theta0)
    g_flat = jax.flatten_util.ravel_pytree(grad)[0]
    fd = []
    for k in range(flat0.size):
        h = 1e-4 * abs(float(flat0[k]))
        e = jnp.zeros_like(flat0).at[k].set(h)
        fd.append((loss_jit(unravel(flat0 + e)) - loss_jit(unravel(flat0 - e))) / (2 * h))
    fd = np.array(fd)
    assert np.all(np.abs(fd) > 0)  # every parameter matters to this loss
    # Central differences of an adaptive solve carry ~2e-5 relative noise (the step
    # sequence changes with the parameters), measured by varying h; autodiff does not.
    np.testing.assert_allclose(np.asarray(g_flat), fd, rtol=1e-4)


def test_vmap_over_inputs_equals_loop(paper2):
    """A batch of piezo signals (step amplitudes per beam) through one compiled solve."""
    amplitudes = np.array([[1.0, 0.5], [-0.3, 2.0], [0.0, 1.0]])
    kw = dict(model=tj.Model(rig=tj.Clamped()), t1=0.3, n_samples=16)
    kw["fields"] = TIP
    vm = jax.vmap(lambda a: tj.simulate(paper2, tj.Step(a), None, check=False, **kw).tip_deflection)(jnp.asarray(amplitudes))
    for i, a in enumerate(amplitudes):
        ref = tj.simulate(paper2, tj.Step(a), None, **kw).tip_deflection
        np.testing.assert_allclose(vm[i], ref, rtol=1e-9, atol=1e-18)
    # Linear in the voltage on the clamped rig: beam 2 of run 1 is 4x beam 2 of run 0, to
    # the solver's tolerance (atol 1e-10 m on deflections of ~1e-5 m: different step sequences).
    scale = float(np.max(np.abs(np.asarray(vm[1][:, 1]))))
    np.testing.assert_allclose(vm[1][:, 1], 4 * vm[0][:, 1], rtol=0, atol=1e-4 * scale)
