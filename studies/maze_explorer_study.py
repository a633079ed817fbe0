"""How ChronoGEM's settings decide whether the maze population spreads through the corridors: the share of
the population in each room over time, for several variants, side by side.

    python studies/maze_explorer_study.py --out benchmarks/results                    # all variants
    python studies/maze_explorer_study.py --variants paper systematic+cap3 --horizon 400

Each variant is a set of ExplorerConfig overrides on a common CPU-sized base (N = 4096, K = 4, a small
NSF). Writes maze_explorer_study.json/.md (room shares at checkpoints, final ESS, seconds) and a PNG of
room shares over time.
"""

from __future__ import annotations

import argparse
import os
import time


# min_ess_fraction=None: the exact density^-temperature weights these variants are measured with (not the
# adaptive tempering that ExplorerConfig's defaults apply for the bodies).
BASE = dict(num_states=4096, branching=4, density_hparams=(("hidden_features", 64), ("num_layers", 4)),
            lr=1e-3, batch_size=2048, min_ess_fraction=None)
VARIANTS = {
    "paper": {},
    "systematic": dict(resampling="systematic"),
    "cap3": dict(max_log_weight_ratio=3.0),
    "systematic+cap3": dict(resampling="systematic", max_log_weight_ratio=3.0),
    "systematic+cap3+4epochs": dict(resampling="systematic", max_log_weight_ratio=3.0, fit_epochs=4),
    "systematic+temp0.5": dict(resampling="systematic", temperature=0.5),
    "systematic+cap3+8epochs": dict(resampling="systematic", max_log_weight_ratio=3.0, fit_epochs=8),
    "systematic+cap3+8epochs+temp0.5": dict(resampling="systematic", max_log_weight_ratio=3.0, fit_epochs=8,
                                            temperature=0.5),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS))
    p.add_argument("--horizon", type=int, default=600)
    p.add_argument("--every", type=int, default=25, help="record room shares every this many steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--collision", choices=["stay", "stop"], default="stop",
                   help="the maze's collision rule (default: stop, the rule its committed results were measured under)")
    p.add_argument("--layout", choices=["default", "compact"], default="default",
                   help="the paper-like default maze, or the compact one (rooms 30 x 30, N = 1024)")
    p.add_argument("--tag", default="cpu")
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--render-only", action="store_true",
                   help="rebuild the markdown and PNG from an existing JSON of this tag (e.g. after a cut-off run)")
    args = p.parse_args()

    import chronogem  # noqa: F401
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table
    from chronogem import envs
    from chronogem.envs.maze import COMPACT_LAYOUT

    env = envs.make("maze", collision=args.collision, **(COMPACT_LAYOUT if args.layout == "compact" else {}))
    base = dict(BASE, num_states=1024) if args.layout == "compact" else BASE
    rooms = [n for n, _ in env.config.rooms]
    path = os.path.join(args.out, f"maze_explorer_study_{args.tag}")
    results = {}
    if args.render_only:
        import json

        with open(path + ".json") as f:
            saved = json.load(f)
        results = {k: dict(v, shares={int(t): x for t, x in v["shares"].items()}) for k, v in saved["results"].items()}
        args.horizon = saved["horizon"]
        base = saved.get("base", base)
    for name in ([] if args.render_only else args.variants):
        results[name] = _run_variant(env, name, base, args)
        write_json(path + ".json", {"device": device_name(), "layout": args.layout,
                                    "base": {k: str(v) for k, v in base.items()},
                                    "horizon": args.horizon, "seed": args.seed, "rooms": rooms, "results": results}, sort_keys=True)

    checkpoints = [t for t in (100, 200, 300, 400, 600, 800, 1000) if t <= args.horizon] + (
        [args.horizon] if args.horizon not in (100, 200, 300, 400, 600, 800, 1000) else [])
    rows = []
    for name, r in results.items():
        for t in checkpoints:
            rows.append([name, t] + r["shares"][t] + [r.get("visited_fraction", ""), r.get("kl_to_uniform", ""), r["ess_median"],
                                                      r["seconds"]])
    uniform = list(env.uniform_room_shares(1.0).values())
    md = (f"# ChronoGEM on the maze: share of the population in each room\n\nDevice: {device_name()}. "
          f"Layout: {args.layout}. Base: {base}; seed {args.seed}. Coverage: the final states on a 5-unit grid "
          "of the free space (fraction of free cells visited, KL to uniform). A uniform spread over the free space gives "
          + ", ".join(f"{n} {u:.2f}" for n, u in zip(rooms, uniform)) + ".\n\n"
          + markdown_table(["variant", "step"] + rooms + ["final: visited fraction", "final: KL to uniform",
                                                         "median ESS of the N*K weights", "seconds"], rows))
    write_atomic(path + ".md", md)
    _plot(path + ".png", results, rooms, uniform)
    print(md)


def _run_variant(env, name: str, base: dict, args: argparse.Namespace) -> dict:
    """One variant's run: room shares every ``args.every`` steps, coverage of the free space, ESS, seconds."""
    import numpy as np

    from chronogem.explorer import Explorer, ExplorerConfig
    from chronogem.metrics import free_space_coverage

    cfg = ExplorerConfig(**{**base, **VARIANTS[name], "horizon": args.horizon, "seed": args.seed})
    shares, ess = {}, []

    def on_step(t, state):
        if t % args.every == 0 or t == args.horizon:
            shares[t] = list(env.room_shares(state.obs).values())

    t0 = time.perf_counter()
    res = Explorer(env, cfg).run(progress=True, log=lambda s: ess.append(s.ess), on_step=on_step)
    xy = np.asarray(res.states.obs)
    cover = free_space_coverage(xy, env.free_cell_mask(5.0), (-100, 100, -100, 100), 5.0)
    print(name, shares[args.horizon], f"ess median {np.median(ess):.0f}", flush=True)
    return {"overrides": {k: v for k, v in VARIANTS[name].items()}, "shares": shares, **cover,
            "ess_last": ess[-1], "ess_median": float(np.median(ess)), "seconds": time.perf_counter() - t0}



def _plot(path: str, results: dict, rooms: list[str], uniform: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rooms), figsize=(4 * len(rooms), 3.2), sharey=True)
    for ax, j, room in zip(axes, range(len(rooms)), rooms):
        for name, r in results.items():
            ts = sorted(r["shares"])
            ax.plot(ts, [r["shares"][t][j] for t in ts], label=name)
        ax.axhline(uniform[j], color="k", ls=":", lw=1)
        ax.set_title(f"room: {room}")
        ax.set_xlabel("ChronoGEM step")
    axes[0].set_ylabel("share of the N states")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    from chronogem.files import save_png

    save_png(path, fig)


if __name__ == "__main__":
    main()
