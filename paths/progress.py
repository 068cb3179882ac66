"""Progress of a programme run: tqdm bars, or one line per finished test without a terminal."""

from __future__ import annotations

import sys


class Progress:
    """tqdm bars: the programme (tests, fractional by stages, with time remaining) and one per
    running test (stages); without a terminal, one line per finished test."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled, self.total, self.done = enabled, total, done
        self.running: dict[str, list] = {}   # id -> [stages_done, n, bar]
        self.slots: dict[str, int] = {}
        self.overall = None
        if enabled:
            from tqdm.auto import tqdm
            self._tqdm = tqdm
            self.overall = tqdm(total=total, initial=done, desc="programme", unit="test", position=0,
                                bar_format="{l_bar}{bar}| {n:.1f}/{total} tests [{elapsed}<{remaining}]")

    def handle(self, msg) -> None:
        kind, tid = msg[0], msg[1]
        if kind == "start":
            _, _, first, n = msg
            bar = None
            if self.enabled:
                slot = min(set(range(1, len(self.slots) + 2)) - set(self.slots.values()))
                self.slots[tid] = slot
                bar = self._tqdm(total=n, initial=first, desc=tid, unit="stage", position=slot, leave=False)
            self.running[tid] = [first, n, bar]
        elif kind == "stage" and tid in self.running:
            _, _, k, n, label = msg
            entry = self.running[tid]
            entry[0] = k
            if entry[2] is not None:
                entry[2].n = k
                entry[2].set_postfix_str(label, refresh=True)
        self._refresh()

    def finish(self, result: dict) -> None:
        entry = self.running.pop(result["test_id"], None)
        self.slots.pop(result["test_id"], None)
        if entry and entry[2] is not None:
            entry[2].close()
        self.done += 1
        line = f"{result['status']:6s} {result['test_id']} ({result.get('seconds', 0):.1f} s)"
        if result["status"] == "failed":
            line += f": {result.get('error', '')}"
        if self.enabled:
            self.overall.write(line, file=sys.stderr)
        else:
            print(f"[{self.done}/{self.total}] {line}", file=sys.stderr, flush=True)
        self._refresh()

    def _refresh(self) -> None:
        if self.overall is not None:
            self.overall.n = self.done + sum(k / max(n, 1) for k, n, _ in self.running.values())
            self.overall.refresh()

    def close(self) -> None:
        for _, _, bar in self.running.values():
            if bar is not None:
                bar.close()
        if self.overall is not None:
            self.overall.close()

