"""Cost of a durable atomic write (``smcilc.cosim.io``) against the same write without the flushes.

Usage (from a clone of the repository, with its ``.venv``)::

    .venv/bin/python benchmarks/atomic_writes.py [--dir FOLDER] [--rounds 7] [--writes 50] [--kb 2]

In interleaved rounds (so that machine noise hits every variant alike) it writes ``--writes`` files of
``--kb`` kB each, three ways, into a scratch folder under ``--dir`` (default: the system's temporary folder;
pass a folder on the file system your results go to, the cost is the file system's):

``durable``
    :func:`smcilc.cosim.io.write_text_atomic`: temporary name, ``fsync`` of the file, rename, ``fsync`` of
    the folder (what every result file, checkpoint and certificate gets);
``atomic``
    the same without the two ``fsync`` calls (``atomic_path(..., durable=False)``);
``plain``
    ``Path.write_text`` (neither atomic nor durable).

It prints the median time per write of each and the difference durable - atomic: what durability costs per
file.  ``smcilc run --out`` writes three result files and, in the first trial, three checkpoint files, then a
checkpoint (two files) every ``--checkpoint-every`` seconds.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from smcilc.cosim.io import atomic_path, write_text_atomic


def _durable(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def _atomic(path: Path, text: str) -> None:
    with atomic_path(path, durable=False) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _plain(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")


VARIANTS = {"durable": _durable, "atomic": _atomic, "plain": _plain}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dir", type=Path, default=None, help="where the scratch folder goes")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds (default 7)")
    parser.add_argument("--writes", type=int, default=50, help="files per variant and round (default 50)")
    parser.add_argument("--kb", type=float, default=2.0, help="size of each file in kB (default 2)")
    args = parser.parse_args(argv)
    text = "x" * int(args.kb * 1024)
    per_write: dict[str, list[float]] = {name: [] for name in VARIANTS}
    with tempfile.TemporaryDirectory(prefix="smcilc-atomic-", dir=args.dir) as scratch:
        names = list(VARIANTS)
        for r in range(args.rounds):
            for name in names[r % len(names):] + names[: r % len(names)]:
                write = VARIANTS[name]
                start = time.perf_counter()
                for i in range(args.writes):
                    write(Path(scratch) / f"{name}-{i}.json", text)
                per_write[name].append((time.perf_counter() - start) / args.writes)
        where = Path(scratch).parent
    med = {name: statistics.median(t) for name, t in per_write.items()}
    print(f"{args.writes} writes of {args.kb:g} kB per variant and round, {args.rounds} interleaved rounds, in {where}")
    for name in VARIANTS:
        print(f"{name:<8} {1e3 * med[name]:8.3f} ms per write (median)")
    print(f"durability costs {1e3 * (med['durable'] - med['atomic']):.2f} ms per file")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
