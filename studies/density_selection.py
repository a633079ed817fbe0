"""The density-model selection study of the paper's appendix, on random-walk state visitations.

    python studies/density_selection.py --out benchmarks/results                 # GPU scale
    python studies/density_selection.py --scale small --out /tmp/sel             # CPU scale
    python studies/density_selection.py --scale small --before benchmarks/results/density_selection_cpu.json

For each environment (data source: a uniform random walk; the paper also used PPO/SAC/ES policies), the
visited states of many rollouts are split into train and held-out halves. Every configuration of every
model is trained for a number of epochs with the held-out log-likelihood measured after each; the score
of a run is the area under that curve (mean over epochs). Following the paper's Algorithm, scores are
min-max normalised across a model's configurations per (environment, data source) and summed; the best
configuration of each model is the argmax. The models are then compared with their best configurations:
a markdown table and a bar plot (AUC min-max normalised across models per environment). The report is
rewritten after each environment, so a run stopped by a time limit keeps the environments it finished.

The Gaussian and the mixture are fitted by their own maximum-likelihood solvers (the closed form, EM;
``solver="exact"``), once: their curve is flat, its value the held-out log-likelihood of that fit. Their
Adam configurations (``solver="adam"``, as the paper trained them) stay in the grid, so the configuration
table shows what the solver is worth. ``--before`` puts an earlier run's table (its JSON) beside the new
one.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time


# Per scale: rollouts, horizon, epochs, and the configurations of each model (grids around the paper's
# selected values; the paper's table lists the full grid it searched).
SCALES = {
    "small": dict(num=64, horizon=64, epochs=4, flow_hidden=[32], flow_layers=[2, 4], lrs=[1e-3, 5e-3]),
    "gpu": dict(num=512, horizon=128, epochs=10, flow_hidden=[128, 500], flow_layers=[4, 8], lrs=[1e-4, 5e-4]),
}


def configurations(scale: dict) -> dict[str, list[dict]]:
    flows = [dict(num_layers=l, hidden_features=h) for l, h in itertools.product(scale["flow_layers"], scale["flow_hidden"])]
    lrs = scale["lrs"]
    return {
        "gaussian": [dict(solver="exact")] + [dict(solver="adam", lr=lr) for lr in lrs],
        "mixture": ([dict(num_mixtures=k, solver="exact") for k in (10, 30)]
                    + [dict(num_mixtures=k, solver="adam", lr=lr) for k in (10, 30) for lr in lrs]),
        "rnade": [dict(num_mixtures=k, hidden_features=50, lr=lr) for k in (10, 20) for lr in lrs],
        "made": [dict(num_mixtures=k, hidden_features=50, lr=lr) for k in (4, 8) for lr in lrs],
        "realnvp": [dict(**f, lr=lr) for f in flows for lr in lrs],
        "maf": [dict(**f, lr=lr) for f in flows for lr in lrs],
        "nsf": [dict(**f, lr=lr) for f in flows for lr in lrs],
    }


def visitations(name: str, num: int, horizon: int, seed: int):
    """All states visited by ``num`` uniform random walks of ``horizon`` steps, as a torch tensor."""
    import jax

    from chronogem import bridge, envs

    env = envs.make(name)

    run = jax.jit(lambda key: envs.random_walk(env, key, num, horizon).reshape(-1, env.obs_dim))
    obs = run(jax.random.key(seed))
    obs = obs[jax.random.permutation(jax.random.key(seed + 1), obs.shape[0])]
    return bridge.to_torch(obs).clone().float()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["maze", "hopper", "halfcheetah", "ant"])
    p.add_argument("--models", nargs="+", default=None, help="models to compare (default: all seven)")
    p.add_argument("--scale", choices=sorted(SCALES), default="gpu")
    p.add_argument("--batch-size", type=int, default=512, help="minibatch size for every model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--tag", default=None, help="file-name suffix (default: gpu or cpu)")
    p.add_argument("--before", default=None, help="JSON of an earlier run, whose best-configuration AUCs the "
                   "report puts beside the new ones (read before anything is written)")
    return p


def _fit_curve(model, train, test, epochs: int) -> list[float]:
    """Held-out log-likelihood after each epoch of ``density.fit`` (-1e9 where not finite); a model fitted
    exactly (closed form or EM) is fitted once and its value repeated for every epoch."""
    import numpy as np

    from chronogem import density

    opt, curve = None, []
    for _ in range(1 if model.fits_exactly else epochs):
        opt = density.fit(model, train, optimizer=opt, standardize=opt is None).optimizer
        ll = -density.cross_entropy(model, test)
        curve.append(ll if np.isfinite(ll) else -1e9)
    return curve * epochs if model.fits_exactly else curve


def main() -> None:
    args = _parser().parse_args()

    import torch
    from tqdm import tqdm

    import chronogem  # noqa: F401
    from chronogem.report import device_name
    from chronogem import density

    scale = SCALES[args.scale]
    before = best_aucs(args.before) if args.before else None
    dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.set_float32_matmul_precision("high")
    from chronogem.cpu_threads import set_torch_cpu_threads

    set_torch_cpu_threads(dev)  # on a CPU beside JAX: see chronogem.cpu_threads
    configs = configurations(scale)
    models = args.models or list(configs)
    runs = [(e, m, i) for e in args.envs for m in models for i in range(len(configs[m]))]
    data, shapes = {}, {}
    for e in args.envs:
        x = visitations(e, scale["num"], scale["horizon"], args.seed).to(dev)
        data[e] = (x[: len(x) // 2], x[len(x) // 2 :])
        shapes[e] = data_shape(x)
    curves: dict[tuple, list[float]] = {}
    fit_seconds: dict[tuple, float] = {}
    t_start = time.perf_counter()
    dev_name = device_name() if dev.type == "cpu" else torch.cuda.get_device_name()
    base = os.path.join(args.out, f"density_selection_{args.tag or ('gpu' if dev.type == 'cuda' else 'cpu')}")
    done: list[str] = []
    md = "no environment finished"
    for e, m, i in tqdm(runs, desc="density selection"):
        train, test = data[e]
        torch.manual_seed(args.seed)
        model = density.make(m, train.shape[1], **configs[m][i], batch_size=args.batch_size).to(dev)
        t0 = time.perf_counter()
        curves[(e, m, i)] = _fit_curve(model, train, test, scale["epochs"])
        fit_seconds[(e, m, i)] = time.perf_counter() - t0
        if all((e, mm, j) in curves for mm in models for j in range(len(configs[mm]))):
            # A whole environment is done: rewrite the report over the finished ones, so that a run cut
            # short by a time limit still leaves the environments it finished.
            done.append(e)
            md = write_report(base, curves, done, args.envs, models, configs, scale, args,
                              time.perf_counter() - t_start, dev_name, fit_seconds, shapes, before)
    print(md)


def data_shape(x) -> dict:
    """What kind of set the models fit: rows, distinct rows, coordinates, constant ones, and the local-PCA
    dimension of the distinct rows over the varying coordinates (chronogem.metrics.local_dimension). A
    set whose local dimension is below its varying coordinates lies on a manifold: it has no density
    there, and a model's held-out likelihood grows with how sharply it fits the thin directions (a
    Gaussian's covariance floor of 1e-6 gives each exactly flat direction 0.5 log(1e6) = 6.9 nats)."""
    from chronogem.metrics import constant_axes, distinct_rows, local_dimension

    distinct = x[distinct_rows(x)]
    constant = constant_axes(distinct)
    local = local_dimension(distinct[:, ~constant])
    return {"states": int(x.shape[0]), "distinct": int(distinct.shape[0]), "dims": int(x.shape[1]),
            "constant": int(constant.sum()), "local_dims": local.median}


def best_aucs(path: str) -> dict:
    """An earlier run's report (its JSON): {"device", "envs", "auc": {model: {env: AUC of the model's best
    configuration}}, "best_config"}."""
    import json

    import numpy as np

    with open(path) as f:
        old = json.load(f)
    auc = {}
    for m, best in old["best_config"].items():
        i = old["configs"][m].index(best)
        auc[m] = {e: float(np.mean(old["curves"][f"{e}/{m}/{i}"])) for e in old["envs"]}
    return {"path": path, "device": old.get("device"), "envs": old["envs"], "auc": auc, "best_config": old["best_config"]}


def write_report(base: str, curves: dict, envs_: list[str], all_envs: list[str], models: list[str],
                 configs: dict, scale: dict, args, elapsed: float, dev_name: str, fit_seconds: dict,
                 shapes: dict, before: dict | None = None) -> str:
    """Select each model's best configuration over the environments in ``envs_`` (the paper's Algorithm)
    and write BASE.json, .md and .png atomically; returns the markdown."""
    import torch

    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import markdown_table

    auc, best, config_rows, comparison, norm = _select(curves, envs_, models, configs, fit_seconds)
    missing = [e for e in all_envs if e not in envs_]
    write_json(base + ".json", {
        "device": dev_name, "scale": args.scale, "scale_params": scale, "envs": envs_, "envs_missing": missing,
        "seconds": elapsed, "batch_size": args.batch_size, "configs": configs,
        "curves": {f"{e}/{m}/{i}": v for (e, m, i), v in curves.items() if e in envs_},
        "fit_seconds": {f"{e}/{m}/{i}": v for (e, m, i), v in fit_seconds.items() if e in envs_},
        "best_config": {m: configs[m][best[m]] for m in models},
        "data": {e: shapes[e] for e in envs_},
        "before": before,
    }, sort_keys=True)
    shape_rows = [[e] + [shapes[e][k] for k in ("states", "distinct", "dims", "constant", "local_dims")]
                  + ["yes" if shapes[e]["local_dims"] < shapes[e]["dims"] - shapes[e]["constant"] else "no"]
                  for e in envs_]
    before_md = "" if before is None else _before_markdown(before, envs_, models, auc, best)
    md = (f"# Density-model selection on random-walk visitations ({args.scale} scale)\n\n"
          f"Device: **{dev_name}**; {scale['num']} rollouts x {scale['horizon']} steps per env, half train / half "
          f"held out; {scale['epochs']} epochs at batch {args.batch_size} (solver=exact: one closed-form or EM "
          f"fit, its value for every epoch); torch on {torch.get_num_threads()} CPU thread(s); {elapsed:.0f} s in "
          "all.\n\n"
          + (f"Not finished: {', '.join(missing)} (the run stopped before these environments).\n\n" if missing else "")
          + "## The data sets\n\nLocal dimension: median local-PCA rank of the distinct states' k-NN neighbourhoods over "
          "the varying coordinates (`chronogem.metrics.local_dimension`). Where it is below them the set lies on a "
          "manifold and has no density there: the held-out likelihoods below then rank how sharply a model fits "
          "the thin directions, not how well it models spread (for a Gaussian, each exactly flat direction is worth "
          "0.5 log(1e6) = 6.9 nats at its covariance floor of 1e-6).\n\n"
          + markdown_table(["env", "states", "distinct", "coordinates", "constant", "local dimension", "on a manifold"],
                           shape_rows) + "\n"
          + "## Configurations (sum over environments of the min-max normalised AUC)\n\n"
          + markdown_table(["model", "configuration", "normalised score", "fit s (all envs)", ""], config_rows)
          + "\n## Models with their best configuration: AUC of held-out log-likelihood (nats)\n\n"
          + markdown_table(["model"] + envs_ + ["mean normalised AUC"], comparison)
          + before_md)
    write_atomic(base + ".md", md)
    _bar_plot(base + ".png", models, envs_, norm, dev_name)
    return md


def _select(curves: dict, envs_: list[str], models: list[str], configs: dict, fit_seconds: dict) -> tuple:
    """The paper's Algorithm: each curve's AUC, min-max normalised across a model's configurations per
    environment and summed; the best configuration of each model; and the models' best AUCs normalised
    across models per environment. Returns (auc, best, config table rows, comparison rows, normalised)."""
    import numpy as np

    auc = {k: float(np.mean(v)) for k, v in curves.items()}
    best, config_rows = {}, []
    for m in models:
        sums = np.zeros(len(configs[m]))
        for e in envs_:
            s = np.array([auc[(e, m, i)] for i in range(len(configs[m]))])
            span = s.max() - s.min()
            sums += (s - s.min()) / span if span > 0 else np.ones_like(s)
        best[m] = int(np.argmax(sums))
        for i, c in enumerate(configs[m]):
            config_rows.append([m, ", ".join(f"{k}={v}" for k, v in c.items()), float(sums[i]),
                                sum(fit_seconds[(e, m, i)] for e in envs_), "**best**" if i == best[m] else ""])
    comparison, norm = [], {}
    for e in envs_:
        s = np.array([auc[(e, m, best[m])] for m in models])
        span = s.max() - s.min()
        for m, v in zip(models, s):
            norm[(e, m)] = float((v - s.min()) / span) if span > 0 else 1.0
    for m in models:
        comparison.append([m] + [auc[(e, m, best[m])] for e in envs_]
                          + [float(np.mean([norm[(e, m)] for e in envs_]))])
    return auc, best, config_rows, comparison, norm


def _before_markdown(before: dict, envs_: list[str], models: list[str], auc: dict, best: dict) -> str:
    from chronogem.report import markdown_table

    shared = [e for e in envs_ if e in before["envs"]]
    rows = [[m] + [v for e in shared for v in (before["auc"][m][e], auc[(e, m, best[m])])]
            for m in models if m in before["auc"]]
    return (f"\n## Beside a reference result: AUC of the best configuration (nats)\n\nReference: "
            f"`{before['path']}` ({before['device']}), read with --before.\n\n"
            + markdown_table(["model"] + [f"{e} {w}" for e in shared for w in ("reference", "this run")], rows))


def _bar_plot(path: str, models: list[str], envs_: list[str], norm: dict, dev_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(1.6 * len(envs_) + 3, 3.5))
    width = 0.8 / len(models)
    for j, m in enumerate(models):
        ax.bar(np.arange(len(envs_)) + j * width, [norm[(e, m)] for e in envs_], width, label=m)
    ax.set_xticks(np.arange(len(envs_)) + 0.4 - width / 2, envs_)
    ax.set_ylabel("AUC (min-max normalised per env)")
    ax.set_title(f"Density models, best configurations ({dev_name})", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    from chronogem.files import save_png

    save_png(path, fig)


if __name__ == "__main__":
    main()
