"""The density-model selection study of the paper's appendix, on random-walk state visitations.

    python benchmarks/density_selection.py --out benchmarks/results                 # GPU scale
    python benchmarks/density_selection.py --scale small --out /tmp/sel             # CPU scale

For each environment (data source: a uniform random walk; the paper also used PPO/SAC/ES policies), the
visited states of many rollouts are split into train and held-out halves. Every configuration of every
model is trained for a number of epochs with the held-out log-likelihood measured after each; the score
of a run is the area under that curve (mean over epochs). Following the paper's Algorithm, scores are
min-max normalised across a model's configurations per (environment, data source) and summed; the best
configuration of each model is the argmax. The models are then compared with their best configurations:
a markdown table and a bar plot (AUC min-max normalised across models per environment). The report is
rewritten after each environment, so a run stopped by a time limit keeps the environments it finished.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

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
        "gaussian": [dict(lr=lr) for lr in lrs],
        "mixture": [dict(num_mixtures=k, lr=lr) for k in (10, 30) for lr in lrs],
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["maze", "hopper", "halfcheetah", "ant"])
    p.add_argument("--models", nargs="+", default=None, help="models to compare (default: all seven)")
    p.add_argument("--scale", choices=sorted(SCALES), default="gpu")
    p.add_argument("--batch-size", type=int, default=512, help="minibatch size for every model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--tag", default=None, help="file-name suffix (default: gpu or cpu)")
    args = p.parse_args()

    import numpy as np
    import torch
    from tqdm import tqdm

    import chronogem  # noqa: F401
    from benchmarks.common import device_name
    from chronogem import density

    scale = SCALES[args.scale]
    dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.set_float32_matmul_precision("high")
    configs = configurations(scale)
    models = args.models or list(configs)
    runs = [(e, m, i) for e in args.envs for m in models for i in range(len(configs[m]))]
    data = {}
    for e in args.envs:
        x = visitations(e, scale["num"], scale["horizon"], args.seed).to(dev)
        data[e] = (x[: len(x) // 2], x[len(x) // 2 :])
    curves: dict[tuple, list[float]] = {}
    t_start = time.perf_counter()
    dev_name = device_name() if dev.type == "cpu" else torch.cuda.get_device_name()
    base = os.path.join(args.out, f"density_selection_{args.tag or ('gpu' if dev.type == 'cuda' else 'cpu')}")
    done: list[str] = []
    md = "no environment finished"
    for e, m, i in tqdm(runs, desc="density selection"):
        train, test = data[e]
        torch.manual_seed(args.seed)
        model = density.make(m, train.shape[1], **configs[m][i], batch_size=args.batch_size).to(dev)
        opt, curve = None, []
        for _ in range(scale["epochs"]):
            opt = density.fit(model, train, optimizer=opt, standardize=opt is None).optimizer
            ll = -density.cross_entropy(model, test)
            curve.append(ll if np.isfinite(ll) else -1e9)
        curves[(e, m, i)] = curve
        if all((e, mm, j) in curves for mm in models for j in range(len(configs[mm]))):
            # A whole environment is done: rewrite the report over the finished ones, so that a run cut
            # short by a time limit still leaves the environments it finished.
            done.append(e)
            md = write_report(base, curves, done, args.envs, models, configs, scale, args,
                              time.perf_counter() - t_start, dev_name)
    print(md)


def write_report(base: str, curves: dict, envs_: list[str], all_envs: list[str], models: list[str],
                 configs: dict, scale: dict, args, elapsed: float, dev_name: str) -> str:
    """Select each model's best configuration over the environments in ``envs_`` (the paper's Algorithm)
    and write BASE.json, .md and .png atomically; returns the markdown."""
    import numpy as np

    from benchmarks.common import markdown_table, write_atomic, write_json

    # The paper's Algorithm: AUC, min-max normalised across a model's configs per environment, summed.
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
                                "**best**" if i == best[m] else ""])
    comparison, norm = [], {}
    for e in envs_:
        s = np.array([auc[(e, m, best[m])] for m in models])
        span = s.max() - s.min()
        for m, v in zip(models, s):
            norm[(e, m)] = float((v - s.min()) / span) if span > 0 else 1.0
    for m in models:
        comparison.append([m] + [auc[(e, m, best[m])] for e in envs_]
                          + [float(np.mean([norm[(e, m)] for e in envs_]))])
    missing = [e for e in all_envs if e not in envs_]
    write_json(base + ".json", {
        "device": dev_name, "scale": args.scale, "scale_params": scale, "envs": envs_, "envs_missing": missing,
        "seconds": elapsed, "batch_size": args.batch_size, "configs": configs,
        "curves": {f"{e}/{m}/{i}": v for (e, m, i), v in curves.items() if e in envs_},
        "best_config": {m: configs[m][best[m]] for m in models},
    })
    md = (f"# Density-model selection on random-walk visitations ({args.scale} scale)\n\n"
          f"Device: **{dev_name}**; {scale['num']} rollouts x {scale['horizon']} steps per env, half train / half "
          f"held out; {scale['epochs']} epochs at batch {args.batch_size}; {elapsed:.0f} s in all.\n\n"
          + (f"Not finished: {', '.join(missing)} (the run stopped before these environments).\n\n" if missing else "")
          + "## Configurations (sum over environments of the min-max normalised AUC)\n\n"
          + markdown_table(["model", "configuration", "normalised score", ""], config_rows)
          + "\n## Models with their best configuration: AUC of held-out log-likelihood (nats)\n\n"
          + markdown_table(["model"] + envs_ + ["mean normalised AUC"], comparison))
    write_atomic(base + ".md", md)
    _bar_plot(base + ".png", models, envs_, norm, dev_name)
    return md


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
    from chronogem.plots import save_png

    save_png(fig, path)


if __name__ == "__main__":
    main()
