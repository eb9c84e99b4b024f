"""Training scenarios drawn ahead of time in a background process.

A training reset draws a fresh scenario (~1.5-2 ms: the Sun/Moon table at a new epoch, the
threat propagated back from its encounter, the background objects), a pure function of
(stream seed, env rank, episode number, curriculum stage, split). With 100-step training
episodes that is a sixth of the env's time on the learner's core, while torch runs on one
thread and the machine's other core idles. `ScenarioPrefetcher` draws each env's next
scenario in a worker process while the current episode runs, with the same
`ScenarioGenerator` code, so the blueprints (and everything trained on them) are
bit-identical with or without it (tested).

The learner's process talks to the worker over a pipe and has no helper threads: requests
are sent and finished draws read (non-blocking) by the env itself, so nothing competes with
the training loop for the GIL (a `concurrent.futures` pool's feeder and result threads did,
and made training slower than drawing inline).

A prefetched draw is used only if it has arrived and its whole key still matches when the
env asks for it: a curriculum stage change, `seed()` or a restored checkpoint discards it and
the draw happens inline, as it does while the worker is still starting (~2 s). If the worker
dies the prefetcher says so once and every later draw is inline: nothing is lost but the
speed. Scripts that create a prefetching env need the usual `if __name__ == "__main__":`
guard (the worker is spawned, not forked: the learner's process holds torch's threads);
without it the worker cannot start and every draw is inline.
"""

from __future__ import annotations

import multiprocessing
import warnings

from satavoid.config import Params
from satavoid.scenario.blueprint import Blueprint
from satavoid.scenario.generator import ScenarioGenerator, Stage


def _worker_main(conn, params: Params) -> None:
    """Worker loop: (request id, seed, index, stage, split) in, (request id, blueprint or
    exception) out, until None or a closed pipe."""
    gen = ScenarioGenerator(params)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        req, seed, index, stage, split = msg
        try:
            out = gen.draw(seed, index, stage=stage, split=split)
        except Exception as exc:  # noqa: BLE001 - reported to the env, which draws inline
            out = exc
        try:
            conn.send((req, out))
        except (EOFError, OSError):
            return


class ScenarioPrefetcher:
    """At most one pending draw per env rank, computed by one background process."""

    def __init__(self, params: Params):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_worker_main, args=(child, params), daemon=True,
                                 name="satavoid-scenario-prefetch")
        self._proc.start()
        child.close()
        self._alive = True
        self._next_req = 0
        self._pending: dict[int, tuple[tuple, int]] = {}  # rank -> (key, request id)
        self._ready: dict[int, object] = {}  # request id -> blueprint or exception
        self.hits = 0
        self.misses = 0

    @staticmethod
    def _key(seed, index, stage, split) -> tuple:
        return (tuple(int(x) for x in seed), int(index), stage, split)

    def _drain(self) -> None:
        """Read every finished draw without waiting; keep only the ones still wanted."""
        wanted = {req for _, req in self._pending.values()}
        try:
            while self._conn.poll():
                req, out = self._conn.recv()
                if req in wanted:
                    self._ready[req] = out
        except (EOFError, OSError) as exc:
            self._broken(exc)

    def request(self, rank: int, seed: tuple[int, int], index: int, stage: Stage,
                split: str) -> None:
        """Start drawing blueprint `index` of stream `seed` for env `rank` (replaces any
        pending draw of that rank)."""
        old = self._pending.pop(rank, None)
        if old is not None:
            self._ready.pop(old[1], None)
        if not self._alive:
            return
        self._drain()
        req = self._next_req
        self._next_req += 1
        try:
            self._conn.send((req, tuple(int(x) for x in seed), int(index), stage, split))
        except (EOFError, OSError) as exc:
            self._broken(exc)
            return
        self._pending[rank] = (self._key(seed, index, stage, split), req)

    def take(self, rank: int, seed: tuple[int, int], index: int, stage: Stage,
             split: str) -> Blueprint | None:
        """The prefetched blueprint if it is exactly this draw and has arrived, else None
        (draw inline: this never waits on the worker)."""
        entry = self._pending.pop(rank, None)
        if entry is not None and self._alive:
            self._drain()
        out = self._ready.pop(entry[1], None) if entry is not None else None
        if (entry is None or out is None or isinstance(out, Exception)
                or entry[0] != self._key(seed, index, stage, split)):
            self.misses += 1
            return None  # an exception drawn there is raised again by the inline draw
        self.hits += 1
        return out

    def _broken(self, exc: BaseException) -> None:
        if self._alive:
            warnings.warn(f"scenario prefetch worker failed ({type(exc).__name__}: {exc}); "
                          "drawing inline from now on (same scenarios, slower)", stacklevel=3)
        self.close()

    def close(self) -> None:
        if not self._alive:
            return
        self._alive = False
        self._pending.clear()
        self._ready.clear()
        try:
            self._conn.send(None)
        except (EOFError, OSError):
            pass
        self._proc.join(timeout=0.2)  # it owns nothing: a worker still starting is ended
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._conn.close()

    def __del__(self):  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
