"""A PPO run's log, ``train_log.csv``: one row per iteration, columns as the rows name them.

The log is kept whole in memory and written whole (atomically) by :mod:`egopose.rl.trainer`, and a copy of it
goes into every checkpoint (:func:`~egopose.rl.checkpoint.save_checkpoint`), so that a resumed run's log is its
checkpoint's: one row per iteration, never a repeated or a half-written one.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from egopose.errors import InputError
from egopose.io import read_bytes, write_text


def render_log(rows: list[dict]) -> str:
    """CSV text of ``rows``: the columns in order of first appearance, blanks where a row has no value."""
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue() if rows else ""


def parse_log(text: str, path: str | Path, repair: bool = True, notes: list[str] | None = None) -> list[dict]:
    """The rows of a log (values as strings). With ``repair``, a last line cut short (no line end, or too few
    fields) is dropped and a repeated iteration keeps its last row (what a resume of an older version appended
    again), each said in ``notes``; any other damage, or any at all without ``repair``, is an
    :class:`InputError` naming the line."""
    if not text:
        return []
    lines = text.splitlines(keepends=True)
    reader = csv.reader(lines)
    header = next(reader)
    if not header or header[0] != "iteration":
        raise InputError(path, "not a training log: its first column is not 'iteration'", line=1)
    rows: dict[int, dict] = {}
    for n, rec in enumerate(reader, start=2):
        last = n == len(lines)
        cut = last and not lines[-1].endswith("\n")
        try:
            if len(rec) != len(header) or cut:
                raise ValueError(f"{len(rec)} fields, the header has {len(header)}" if not cut else "cut short")
            it = int(rec[0])
        except ValueError as e:
            if repair and last:
                if notes is not None:
                    notes.append(f"{path}: line {n} is damaged ({e}); dropped it")
                break
            raise InputError(path, f"damaged row ({e}); repair or remove it", line=n) from None
        if it in rows:
            if not repair:
                raise InputError(path, f"iteration {it} is logged twice", line=n)
            if notes is not None:
                notes.append(f"{path}: iteration {it} was logged twice; kept its last row")
        rows[it] = dict(zip(header, rec))
    return [rows[i] for i in sorted(rows)]


def read_log_file(path: str | Path, notes: list[str] | None = None) -> list[dict]:
    """:func:`parse_log` of a log file (repairing it); ``[]`` when there is none."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        text = read_bytes(path).decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "not a text file") from None
    return parse_log(text, path, notes=notes)


def append_log_row(path: str | Path, row: dict) -> None:
    """Add one row to a CSV log, rewriting the file atomically (a log written with other columns, by an older
    version, gains the new ones: blanks where a row had no value)."""
    write_text(path, render_log(read_log_file(path) + [row]))
