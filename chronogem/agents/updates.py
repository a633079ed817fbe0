"""A loop iteration's gradient updates, in each of the update modes (``chronogem.agents.config``).

``make_updates`` returns a callable ``run(n) -> losses`` that samples n minibatches from the replay buffer,
optionally rewrites each (``relabel``: RND's and SMM's current intrinsic reward) and takes n SAC updates,
returning the last update's losses. Nothing in it synchronises with the host.

- eager, compile: a Python loop over ``SAC.update`` or its ``torch.compile`` form.
- cuda-graph, cuda-graph-compiled (``GraphedUpdates``): a block of updates, sampling included, recorded
  once in one CUDA graph and replayed, so an iteration's 32 updates are one launch with no Python or
  per-kernel launch overhead between them. The replay generator is registered with the graph, so every
  replay draws fresh minibatches from it.
"""

from __future__ import annotations

from typing import Callable, Protocol

import torch
from torch import Tensor

from chronogem.agents.config import GRAPH_MODES, UPDATE_MODES
from chronogem.agents.learner import SAC, Batch, Losses
from chronogem.agents.replay import ReplayBuffer

Relabel = Callable[[Batch], Batch]  # a sampled minibatch -> the minibatch to learn from (graph-safe)


class Updates(Protocol):
    mode: str

    def __call__(self, n: int) -> Losses:
        """Take ``n`` >= 1 updates on fresh minibatches; the last one's losses."""
        ...


def _sample(buffer: ReplayBuffer, batch_size: int, generator: torch.Generator | None,
            relabel: Relabel | None) -> Batch:
    batch = buffer.sample(batch_size, generator)
    return relabel(batch) if relabel is not None else batch


class EagerUpdates:
    """``fn`` (``SAC.update`` or a compiled form) called once per update from Python."""

    def __init__(self, mode: str, fn: Callable[[Batch], Losses], buffer: ReplayBuffer, batch_size: int,
                 generator: torch.Generator | None, relabel: Relabel | None = None):
        self.mode = mode
        self.fn = fn
        self.buffer = buffer
        self.batch_size = batch_size
        self.generator = generator
        self.relabel = relabel

    def __call__(self, n: int) -> Losses:
        losses: Losses = {}
        for _ in range(n):
            losses = self.fn(_sample(self.buffer, self.batch_size, self.generator, self.relabel))
        return losses


class GraphedUpdates:
    """Blocks of ``block`` updates (sampling and relabelling included) captured in one CUDA graph each.

    A call of n updates replays the block graph n // block times and a one-update graph n % block times,
    each captured on first use. The first ``warmup`` calls run eagerly on the capture stream: they are real
    updates, and they create the optimiser state (and, compiled, the kernels) before anything is recorded.
    Capturing needs what ``SAC`` provides on a GPU: capturable optimisers, every state written in place,
    no host synchronisation. Whatever changes the learner afterwards must keep its tensors: a module's
    ``load_state_dict`` copies in place, an optimiser's does not (build new updates after it)."""

    def __init__(self, mode: str, fn: Callable[[Batch], Losses], sac: SAC, buffer: ReplayBuffer,
                 batch_size: int, generator: torch.Generator | None, relabel: Relabel | None = None,
                 block: int = 1, warmup: int = 3):
        if sac.device.type != "cuda":
            raise ValueError(f"GraphedUpdates: CUDA graphs need the learner on a GPU, it is on {sac.device}")
        if sac.grad_mean is not None:
            raise ValueError("GraphedUpdates: the data-parallel update (grad_mean) is not captured; use eager, "
                             "or compile with several processes")
        if block < 1 or warmup < 1:
            raise ValueError(f"GraphedUpdates: block and warmup must be >= 1, got {block}, {warmup}")
        self.mode = mode
        self.fn = fn
        self.buffer = buffer
        self.batch_size = batch_size
        # A torch without graph-safe generators (register_generator_state) samples the replay from the
        # default CUDA generator, which every capture registers by itself.
        self.generator = generator if hasattr(torch.cuda.CUDAGraph, "register_generator_state") else None
        self.relabel = relabel
        self.block = block
        self.warmup = warmup
        self.calls = 0
        self.stream = torch.cuda.Stream(sac.device)
        self.graphs: dict[int, tuple[torch.cuda.CUDAGraph, list[str], Tensor]] = {}

    def _updates(self, n: int) -> tuple[list[str], Tensor]:
        losses: Losses = {}
        for _ in range(n):
            losses = self.fn(_sample(self.buffer, self.batch_size, self.generator, self.relabel))
        names = list(losses)
        return names, torch.stack([losses[k].float() for k in names])

    def _capture(self, n: int) -> tuple[torch.cuda.CUDAGraph, list[str], Tensor]:
        graph = torch.cuda.CUDAGraph()
        if self.generator is not None:
            # Registered, the generator's offset advances at every replay: fresh minibatches each time.
            graph.register_generator_state(self.generator)
        # On the stream the warm-up ran on: autograd's accumulators keep the stream they first ran on.
        with torch.cuda.graph(graph, stream=self.stream, capture_error_mode="thread_local"):
            names, packed = self._updates(n)
        return graph, names, packed

    def __call__(self, n: int) -> Losses:
        current = torch.cuda.current_stream()
        if self.calls < self.warmup:
            self.stream.wait_stream(current)
            with torch.cuda.stream(self.stream):
                names, packed = self._updates(n)
            current.wait_stream(self.stream)
            self.calls += 1
            return dict(zip(names, packed.unbind()))
        blocks, single = divmod(n, self.block)
        plan = [self.block] * blocks + [1] * single
        for size in plan:
            if size not in self.graphs:
                self.graphs[size] = self._capture(size)
            graph = self.graphs[size][0]
            graph.replay()  # the capture only records: this replay is the update
        self.calls += 1
        _, names, packed = self.graphs[plan[-1]]
        return dict(zip(names, packed.clone().unbind()))


def make_updates(sac: SAC, buffer: ReplayBuffer, batch_size: int, generator: torch.Generator | None, mode: str,
                 relabel: Relabel | None = None, block: int = 1) -> Updates:
    """The updates of ``mode`` (a resolved mode: ``resolve_update_mode``) for this learner and buffer;
    ``block`` is how many updates a graph holds (a loop's updates per iteration)."""
    if mode not in UPDATE_MODES:
        raise ValueError(f"update mode must be one of {UPDATE_MODES}, got {mode!r}")
    if mode == "eager":
        fn = sac.update
    else:
        fn = sac.compiled_update(None) if mode in ("compile", "cuda-graph-compiled") else sac.update
    if mode in GRAPH_MODES:
        return GraphedUpdates(mode, fn, sac, buffer, batch_size, generator, relabel, block)
    return EagerUpdates(mode, fn, buffer, batch_size, generator, relabel)
