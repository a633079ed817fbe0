"""Re-weight a finished `c3po evaluate` run: the EWGA of its AUC matrix with the entropies of its evaluation
sets estimated again by ``chronogem.metrics.entropy_upper_bound`` as the library computes it (for instance
with another entropy model), without the policies, which need not be at hand.

    python studies/ewga_reweight.py benchmarks/results/c3po_eval_hopper/results.json \
        --out benchmarks/results/c3po_eval_hopper/ewga_reweighted

Writes OUT.md and OUT.json: the evaluation's and the re-estimated entropies, weights and EWGA per policy, with
the AUCs unchanged.
The entropy states are chosen as `c3po evaluate` chose them (the run's ``entropy_of``: the whole goal
file, or the evaluation split, subsampled to ``entropy_max_states`` with the same seed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np


from chronogem.files import write_json, write_text  # noqa: E402
from chronogem.report import markdown_table  # noqa: E402


def eval_config(results: dict):
    """The run's EvalConfig (its entropy estimate rebuilt with the current defaults for fields it predates)."""
    from c3po.crossval import EvalConfig
    from chronogem.metrics import EntropyConfig

    def known(cls, values):
        names = {f.name for f in dataclasses.fields(cls)}
        return {k: v for k, v in values.items() if k in names}

    cfg = dict(results["config"])
    ent = dict(cfg["entropy"], hparams=tuple(tuple(p) for p in cfg["entropy"]["hparams"]))
    cfg["entropy"] = EntropyConfig(**known(EntropyConfig, ent))
    cfg["seeds"] = tuple(cfg["seeds"])
    return EvalConfig(**known(EvalConfig, cfg))


def main(argv: list[str] | None = None) -> int:
    from c3po.crossval import evaluation_states
    from c3po.evaluate import entropy_weights, ewga
    from chronogem.dataset import load_goals
    from chronogem.metrics import entropy_upper_bound

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", help="results.json of a `c3po evaluate` run")
    parser.add_argument("--out", required=True, help="output path without extension (OUT.md, OUT.json)")
    args = parser.parse_args(argv)
    with open(args.results) as f:
        results = json.load(f)
    run_config = eval_config(results)
    config = run_config.entropy
    sets = results["eval_sets"]
    states = {s: evaluation_states(load_goals(results["sources"][s], env=results["env"]), run_config)[1]
              for s in sets}
    fits = {s: entropy_upper_bound(states[s], config) for s in sets}
    new_h = [fits[s]["cross_entropy"] for s in sets]
    old_h = [results["entropy"][s] for s in sets]
    auc = np.asarray(results["auc"])
    per_seed = np.asarray(results["auc_per_seed"])  # (P, S, seeds)
    new_ewga = ewga(auc, new_h)
    new_ewga_seeds = np.stack([ewga(per_seed[..., k], new_h) for k in range(per_seed.shape[-1])], -1)
    out = {"source": args.results, "eval_sets": sets, "policies": results["policies"], "auc": auc.tolist(),
           "entropy_config": dataclasses.asdict(config),
           "entropy_old": old_h, "entropy_new": new_h, "entropy_new_se": [fits[s]["standard_error"] for s in sets],
           "dims": [fits[s]["dims"] for s in sets], "constant_axes": [fits[s]["constant_axes"] for s in sets],
           "weights_old": entropy_weights(old_h).tolist(), "weights_new": entropy_weights(new_h).tolist(),
           "ewga_old": results["ewga"], "ewga_new": new_ewga.tolist(),
           "ewga_new_std": new_ewga_seeds.std(-1, ddof=1).tolist()}
    lines = [f"# EWGA of `{args.results}` re-weighted\n",
             f"The AUC matrix is the run's ({results['env']}, device of the run: {results.get('device')}); the "
             f"entropies of the evaluation sets are estimated again with `{config.density}` "
             f"{dict(config.hparams)}, constant coordinates left out: {out['dims']} coordinates modelled, "
             f"{[len(c) for c in out['constant_axes']]} left out.\n",
             markdown_table(["evaluation set", "entropy in the evaluation (nats)", "entropy re-estimated (nats)",
                             "weight in the evaluation", "weight re-estimated"],
                            [[s, f"{old_h[i]:.3g}", f"{new_h[i]:.3g} ± {out['entropy_new_se'][i]:.2g}",
                              f"{out['weights_old'][i]:.3g}", f"{out['weights_new'][i]:.3g}"]
                             for i, s in enumerate(sets)]).rstrip("\n"), "",
             markdown_table(["policy", *(f"AUC on {s}" for s in sets), "EWGA in the evaluation", "EWGA re-weighted"],
                            [[name, *(f"{a:.3g}" for a in auc[p]), f"{results['ewga'][p]:.3g}",
                              f"{new_ewga[p]:.3g} ± {out['ewga_new_std'][p]:.2g}"]
                             for p, name in enumerate(results["policies"])]).rstrip("\n")]
    write_json(args.out + ".json", out, default=float)
    write_text(args.out + ".md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
