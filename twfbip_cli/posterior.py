"""`twfbip posterior`: sample the posterior of a fit's free values with NUTS.

    twfbip posterior RESULT.json LOG.csv [LOG2.csv ...] [--prior 'NAME~DIST(a,b)']...
        [--draws N] [--chains C] [--warmup W] [--seed S] --out post.npz [--json post.json]
        [--plot corner.png] [--quiet]

Rebuilds the fit from its result file and logs (`sysid.uncertainty.rebuild`) and samples
the posterior: the fit's Gaussian likelihood, the priors (`--prior`, the distributions of
`montecarlo --vary`; a flat prior on the physical scale for the others) and NUTS in the
fit's coordinates, the chains a `vmap`, starting at the fit, with the fit's Gauss-Newton
covariance as the metric (`sysid.uncertainty.posterior`; needs the optional extra
`[bayes]`, blackjax). `--out` holds the draws (`twfbip montecarlo --from-posterior` reads
it); the JSON holds means, standard deviations, 95 % intervals, R-hat, effective sample
sizes and divergences. Exit status: 0 sampled (chains that disagree, R-hat >= 1.01, or
divergences warn), 1 the sampler failed (nothing written), 2 bad input.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from twfbip_jax.files import write_json

from .args import EXIT_FAILED, Parser, UsageError, check_output_paths, int_at_least, progress, write_results
from .fit_result import add_result_arguments, rebuild_fit


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="twfbip posterior",
        description="Sample the posterior of a fit's free values (a result file of `twfbip fit`) with NUTS, "
        "starting at the fit with its covariance as the metric; report R-hat, effective sample size and divergences.",
    )
    add_result_arguments(p)
    p.add_argument("--prior", action="append", default=[], metavar="'NAME~DIST(a,b)'",
                   help="prior of a free value: normal(mean, sd), lognormal(median, factor) or uniform(lo, hi) "
                        "(bounds); repeatable (default: flat on the physical scale)")
    p.add_argument("--draws", type=int_at_least(10), default=1000, metavar="N", help="draws kept per chain (default 1000)")
    p.add_argument("--chains", type=int_at_least(1), default=4, metavar="C",
                   help="chains, run as one vmapped batch (default 4; R-hat needs 2 or more)")
    p.add_argument("--warmup", type=int_at_least(10), default=300, metavar="W",
                   help="warm-up draws per chain that tune the step size, then dropped (default 300)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the chains' starts and draws (default 0)")
    p.add_argument("--out", required=True, metavar="post.npz", help="write the draws (.npz, atomically)")
    p.add_argument("--json", default=None, metavar="post.json",
                   help="write the summary and diagnostics (JSON; default beside --out, with .json)")
    p.add_argument("--plot", metavar="corner.png", help="corner plot of the draws (.png, .pdf, .svg; default: none)")
    p.add_argument("--quiet", action="store_true", help="no progress output (default: progress on stderr)")
    return p


def main(argv: list[str]) -> int:
    """Entry point of `twfbip posterior`; `argv` excludes the subcommand name."""
    import jax
    import jax.numpy as jnp

    from sysid.uncertainty.posterior import PosteriorError, RHAT_OK, sample_problem, write_npz
    from sysid.uncertainty.priors import PriorError, Priors
    from sysid.uncertainty.rebuild import wald

    args = build_parser().parse_args(argv)
    say = progress(args.quiet)
    if not args.out.lower().endswith(".npz"):
        raise UsageError(f"--out {args.out}: expected a .npz file")
    json_path = args.json or os.path.splitext(args.out)[0] + ".json"
    check_output_paths({"--out": args.out, "--json": json_path, "--plot": args.plot}, figures=("--plot",))
    fit = rebuild_fit(args.result, args.logs)
    try:
        priors = Priors.build(args.prior, fit.labels)
    except PriorError as e:
        raise UsageError(str(e)) from None
    free = fit.problem.free
    z_hat = np.zeros(len(fit.labels))
    values, stderr, corr = wald(fit.data, fit.labels)
    dvalues = np.abs(np.diag(np.asarray(jax.jacfwd(free.values)(jnp.asarray(z_hat)))))
    if np.all(np.isfinite(stderr)) and np.all(np.isfinite(corr)):
        se_z = stderr / dvalues
        precision = np.linalg.inv(corr * np.outer(se_z, se_z))
    else:  # values the data do not bound: the metric from the Jacobian, with the priors' curvature
        from sysid.problem.residuals import residual_jacobian

        say("the fit has values without a standard error: the metric comes from the Jacobian and the priors")
        _, J, _ = residual_jacobian(jnp.asarray(z_hat), fit.problem)
        J = np.asarray(J)
        precision = J.T @ J / fit.sigma2
    if len(priors):
        Jp = np.asarray(jax.jacfwd(lambda z: priors.residuals(free.values(z)))(jnp.asarray(z_hat)))
        precision = precision + Jp.T @ Jp
    try:
        cov_z = np.linalg.inv(precision)
    except np.linalg.LinAlgError:
        cov_z = np.full_like(precision, np.nan)
    say(f"sampling {', '.join(fit.labels)}: {args.chains} chains x ({args.warmup} warm-up + {args.draws}) NUTS draws; "
        "the first call compiles (minutes)")
    try:
        chains = sample_problem(fit.problem, z_hat, cov_z, priors=priors, sigma2=fit.sigma2, chains=args.chains,
                                draws=args.draws, warmup=args.warmup, seed=args.seed)
    except PosteriorError as e:
        if "blackjax" in str(e):
            raise UsageError(str(e)) from None
        print(f"twfbip posterior: error: {e}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    if not np.all(np.isfinite(chains.values)):
        print("twfbip posterior: error: the sampler produced non-finite draws; nothing written", file=sys.stderr)
        return EXIT_FAILED
    summary = {"result": args.result, "logs": list(args.logs), "priors": list(args.prior),
               "fit": {"estimates": dict(zip(fit.labels, values.tolist())), "stderr": dict(zip(fit.labels, stderr.tolist()))},
               **chains.summary_json()}
    say(f"sampled in {chains.seconds:.1f} s, compile included ({summary['draws_per_second']:.3g} draws per second)")
    print(f"{'parameter':<14} {'fit':>12} {'stderr':>10} {'posterior mean':>15} {'sd':>10} {'R-hat':>7} {'ESS':>7}")
    for k, label in enumerate(fit.labels):
        print(f"{label:<14} {values[k]:12.6g} {stderr[k]:10.3g} {summary['mean'][label]:15.6g} "
              f"{summary['sd'][label]:10.3g} {chains.rhat[k]:7.3f} {chains.ess[k]:7.0f}")
    print(f"{summary['divergences']} divergences, acceptance {summary['acceptance']:.2f}, "
          f"{summary['leapfrog_steps_per_draw']:.1f} leapfrog steps per draw")
    if not summary["converged"]:
        print(f"twfbip posterior: warning: the chains disagree (R-hat >= {RHAT_OK}): draw more (--draws) or "
              "give the unbounded values a prior", file=sys.stderr)
    if summary["divergences"]:
        print(f"twfbip posterior: warning: {summary['divergences']} divergent transitions: the draws may miss "
              "part of the posterior", file=sys.stderr)

    def plot(path):
        from sysid.uncertainty.plots import plot_corner

        plot_corner(fit.labels, chains.flat(), path, values, stderr)

    writers = ((args.out, lambda path: write_npz(path, chains)), (json_path, lambda path: write_json(path, summary)),
               (args.plot, plot))
    return write_results(writers, "twfbip posterior", say)
