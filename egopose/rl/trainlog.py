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


def run_iterations(trainer, desc: str, postfix: dict) -> list[dict]:
    """The training loop both PPO trainers share: ``trainer.iterate()`` until ``trainer.cfg.iterations`` or
    ``trainer.cfg.time_limit_s``; each row goes to ``OUT/train_log.csv`` (rewritten whole, after the checkpoint
    that holds it: ``trainer.save()`` every ``cfg.checkpoint_every`` iterations and at the end), TensorBoard
    (``OUT/tb``), the progress bar (``postfix``: label -> (row key, format)) and ``trainer.callback``.
    ``trainer`` has ``out``, ``cfg``, ``iteration``, ``log_rows``, ``progress``, ``callback``, ``iterate()``,
    ``save()``. Returns this call's rows."""
    import time

    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from egopose.io import remove_stale_temps, write_text
    from egopose.rl.checkpoint import LOG_FILE

    trainer.out.mkdir(parents=True, exist_ok=True)
    log_path = trainer.out / LOG_FILE
    remove_stale_temps(log_path)  # what a killed write of the log left
    if trainer.log_rows:  # the resumed checkpoint's log replaces whatever a killed run left
        write_text(log_path, render_log(trainer.log_rows))
    cfg = trainer.cfg
    writer = SummaryWriter(str(trainer.out / "tb"), purge_step=trainer.iteration + 1)
    rows, start = [], time.time()
    bar = tqdm(total=cfg.iterations, initial=trainer.iteration, desc=desc, unit="it", disable=not trainer.progress)
    try:
        while trainer.iteration < cfg.iterations:
            row = trainer.iterate()
            rows.append(row)
            trainer.log_rows.append(row)
            for k, v in row.items():
                if k != "iteration":
                    writer.add_scalar(k if not k.startswith("r_") else f"reward/{k[2:]}", v, trainer.iteration)
            if trainer.iteration % cfg.checkpoint_every == 0 or trainer.iteration == cfg.iterations:
                trainer.save()  # the checkpoint holds the log with this row ...
            write_text(log_path, render_log(trainer.log_rows))  # ... and the run's copy follows it
            bar.update(1)
            bar.set_postfix(**{label: format(row[key], fmt) for label, (key, fmt) in postfix.items()})
            if trainer.callback:
                trainer.callback(row)
            if cfg.time_limit_s and time.time() - start > cfg.time_limit_s:
                trainer.save()
                break
    finally:
        bar.close()
        writer.close()
    return rows
