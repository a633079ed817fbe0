"""NSF at ChronoGEM's size: training steps/s at batch 2^11, log_prob throughput over 2^19 states, and held-out
log-likelihood, for nflows and zuko, eager and under torch.compile, side by side in one run.

    python benchmarks/density_speed.py --out benchmarks/results              # the GPU run
    python benchmarks/density_speed.py --small --out /tmp/bench              # CPU smoke test

Data: ant states (D = 39) from uniform random-walk rollouts of the MJX env, or ``--synthetic`` (a warped
Gaussian mixture of the same dimension, no MJX compile). Every variant trains the same number of steps
from the same seed on the same data, so held-out log-likelihood says whether a faster variant is as good.
The per-ChronoGEM-step estimate is 1 epoch over 2^19 states (256 steps at 2^11) plus scoring 2^19 states.
Each variant's result is written as soon as it is measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
import traceback



@dataclasses.dataclass(frozen=True)
class Variant:
    label: str
    backend: str
    hidden: int
    compile_train: str | None  # None: eager; else a torch.compile mode
    compile_score: str | None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--tag", default=None)
    p.add_argument("--small", action="store_true", help="tiny sizes for a CPU smoke test")
    p.add_argument("--synthetic", action="store_true", help="synthetic data instead of ant rollouts")
    p.add_argument("--train-steps", type=int, default=300, help="steps of the held-out-likelihood run")
    p.add_argument("--lr", type=float, default=1e-4, help="learning rate of the held-out-likelihood run")
    p.add_argument("--variants", nargs="+", default=None, help="labels of the variants to run (default all)")
    return p


def _variants(dim: int, layers: int, hidden: int) -> list[Variant]:
    from chronogem import density

    # zuko's NSF has one plain MLP per layer: at the same width it has about half nflows' parameters, so a
    # wider zuko model is measured too, with the width that matches nflows' parameter count.
    nflows_params = density.make("nsf", dim, num_layers=layers, hidden_features=hidden).num_parameters()
    matched = _matched_zuko_width(dim, layers, nflows_params)
    return [
        Variant("nflows eager", "nflows", hidden, None, None),
        Variant("zuko eager", "zuko", hidden, None, None),
        Variant("zuko compiled", "zuko", hidden, "default", "default"),
        Variant(f"zuko (width {matched}) compiled", "zuko", matched, "default", "default"),
        Variant("nflows compiled", "nflows", hidden, "default", "default"),
        Variant("zuko compiled + CUDA graphs", "zuko", hidden, "reduce-overhead", "reduce-overhead"),
    ]


def _markdown(records: list[dict], tag: str, device_name: str, dim: int, layers: int, batch: int, n_score: int,
              args: argparse.Namespace) -> str:
    import torch

    from chronogem.report import markdown_table

    rows = [[r["variant"], r.get("params", ""), r.get("train_ms_per_step", r.get("error", "")), r.get("score_s", ""),
             r.get("chronogem_step_s", ""), r.get("held_out_log_likelihood", ""), r.get("compile_s", "")]
            for r in records]
    return (f"# NSF speed at ChronoGEM size ({tag})\n\nDevice: **{device_name}**, torch {torch.__version__}, TF32 on. "
            f"D = {dim}, {layers} layers, batch {batch}; scoring {n_score} states; held-out log-likelihood after "
            f"{args.train_steps} steps at lr {args.lr} on the same data and seed.\n\n"
            + markdown_table(["variant", "parameters", "train ms/step", f"score {n_score} s",
                              "ChronoGEM step s (256 train steps + scoring)", "held-out log-lik (nats)",
                              "compile s"], rows))


def main() -> None:
    args = _parser().parse_args()

    import torch

    import chronogem  # noqa: F401
    from chronogem.files import write_text as write_atomic, write_json

    cuda = torch.cuda.is_available()
    dev = torch.device("cuda" if cuda else "cpu")
    torch.set_float32_matmul_precision("high")  # TF32 matmuls, as in the measurements quoted in the issue
    dim, batch = 39, 2**11
    n_score = 2**12 if args.small else 2**19
    n_train = 2**13 if args.small else 2**19
    layers, hidden = (2, 32) if args.small else (8, 512)
    device_name = torch.cuda.get_device_name() if cuda else "CPU"
    tag = args.tag or ("gpu" if cuda else "cpu")
    print(f"device: {device_name}", flush=True)

    data = _data(dim, n_train + n_score, args.synthetic, args.small).to(dev)
    train, held_out = data[:n_train], data[n_train:]
    print(f"data: {tuple(data.shape)} ({'synthetic' if args.synthetic else 'ant random walk'})", flush=True)

    variants = _variants(dim, layers, hidden)
    if args.variants:
        variants = [v for v in variants if v.label in args.variants]

    records = []
    path = os.path.join(args.out, f"density_speed_{tag}")
    for v in variants:
        rec = {"variant": v.label, "backend": v.backend, "hidden": v.hidden, "layers": layers}
        try:
            rec.update(_measure(v, dim, layers, batch, train, held_out, args, dev))
        except Exception as err:  # a variant that does not compile is a result, not a crash
            rec["error"] = f"{type(err).__name__}: {str(err)[:400]}"
            traceback.print_exc()
        records.append(rec)
        print({k: (f"{x:.4g}" if isinstance(x, float) else x) for k, x in rec.items()}, flush=True)
        write_json(path + ".json", {"device": device_name, "dim": dim, "batch": batch, "n_score": n_score,
                                    "torch": torch.__version__, "results": records}, sort_keys=True)
        if cuda:
            torch.cuda.empty_cache()
    md = _markdown(records, tag, device_name, dim, layers, batch, n_score, args)
    write_atomic(path + ".md", md)
    print(md)


def _matched_zuko_width(dim: int, layers: int, target: int) -> int:
    from chronogem import density

    best, best_gap = 64, float("inf")
    for h in range(64, 2049, 32):
        n = density.make("nsf", dim, num_layers=layers, hidden_features=h, backend="zuko").num_parameters()
        if abs(n - target) < best_gap:
            best, best_gap = h, abs(n - target)
        if n > target:
            break
    return best


def _data(dim: int, n: int, synthetic: bool, small: bool):
    import torch

    if not synthetic:
        try:
            return _ant_states(n, small)
        except Exception:
            traceback.print_exc()
            print("falling back to synthetic data", flush=True)
    g = torch.Generator().manual_seed(0)
    centres = 3 * torch.randn(8, dim, generator=g)
    z = centres[torch.randint(8, (n,), generator=g)] + torch.randn(n, dim, generator=g)
    return torch.tanh(z / 3) * 2 + 0.1 * z


def _ant_states(n: int, small: bool):
    import jax

    from chronogem import bridge, envs

    env = envs.make("ant")
    horizon = 16 if small else 128
    num = -(-n // horizon)

    run = jax.jit(lambda key: envs.random_walk(env, key, num, horizon).reshape(-1, env.obs_dim))
    obs = run(jax.random.key(0))
    perm = jax.random.permutation(jax.random.key(1), obs.shape[0])[:n]
    return bridge.to_torch(obs[perm]).clone().float().cpu()


def _time_scoring(score_fn, held_out, sync) -> tuple[float, float]:
    """(seconds of the first, compiling, chunk; seconds to score all of ``held_out`` in chunks of 2^15)."""
    import torch

    chunk = 2**15
    n_score = held_out.shape[0] // chunk * chunk or held_out.shape[0]
    chunk = min(chunk, n_score)
    t0 = time.perf_counter()
    with torch.no_grad():
        score_fn(held_out[:chunk])
        sync()
    compile_score_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with torch.no_grad():
        out = [score_fn(held_out[i : i + chunk]) for i in range(0, n_score, chunk)]
        sync()
    score_s = (time.perf_counter() - t0) * (held_out.shape[0] / n_score)
    assert torch.isfinite(torch.cat(out)).all()
    return compile_score_s, score_s


def _measure(v: Variant, dim, layers, batch, train, held_out, args, dev) -> dict:
    import torch

    from chronogem import density

    torch.manual_seed(0)
    model = density.make("nsf", dim, num_layers=layers, hidden_features=v.hidden, backend=v.backend,
                         lr=args.lr, batch_size=batch).to(dev)
    model.set_standardization(train)
    opt = density.make_optimizer(model)
    step_fn = density.fit_step
    score_fn = model.log_prob
    t0 = time.perf_counter()
    if v.compile_train:
        step_fn = torch.compile(density.fit_step, mode=v.compile_train)
    if v.compile_score:
        score_fn = torch.compile(model.log_prob, mode=v.compile_score)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

    batches = train[: (train.shape[0] // batch) * batch].view(-1, batch, dim)
    model.train()
    for i in range(3):  # warm-up (and compilation)
        step_fn(model, opt, batches[i % len(batches)])
    sync()
    compile_train_s = time.perf_counter() - t0
    timed = 20 if args.small else 50
    t0 = time.perf_counter()
    for i in range(timed):
        loss = step_fn(model, opt, batches[i % len(batches)])
    sync()
    train_ms = (time.perf_counter() - t0) / timed * 1e3
    float(loss)

    # Carry on training the same model to a fixed step count (the same for every variant, from the same
    # seed and data), then score held-out states: the likelihood the speed was bought at.
    done = 3 + timed
    for i in range(done, max(done, args.train_steps)):
        step_fn(model, opt, batches[i % len(batches)])
    model.eval()
    held_out_ll = -density.cross_entropy(model, held_out, batch_size=2**15)

    compile_score_s, score_s = _time_scoring(score_fn, held_out, sync)
    steps_per_epoch = 2**19 // batch
    return {
        "params": model.num_parameters(),
        "train_ms_per_step": train_ms,
        "score_s": score_s,
        "chronogem_step_s": steps_per_epoch * train_ms / 1e3 + score_s * (2**19 / held_out.shape[0]),
        "held_out_log_likelihood": held_out_ll,
        "compile_s": compile_train_s + compile_score_s,
    }


if __name__ == "__main__":
    main()
