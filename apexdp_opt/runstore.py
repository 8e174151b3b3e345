"""A run's folder: run.json (what --resume reads), cases.jsonl (one record per finished case,
appended and synced at once, so that a crash loses at most the cases in flight) and the checks
that keep a run from overwriting another."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .errors import ApexError
from .outfiles import write_text
from .report import check_out_dir

CASES_FILE = "cases.jsonl"
RUN_FILE = "run.json"
CLUSTER_FILE = "cluster.json"


def open_run(out: Path, settings: dict[str, Any], resume: bool) -> None:
    """Check the report folder before computing; a fresh run writes run.json (what --resume reads)
    and refuses a folder that already holds cases."""
    check_out_dir(out)
    if not resume and (out / CASES_FILE).exists():
        raise ApexError(f"{out / CASES_FILE} exists: resume it (--resume {out}) or choose another --out")
    if not resume:
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / RUN_FILE, json.dumps(settings, indent=2))


def read_cases(path: Path) -> tuple[list[dict[str, Any]], int | None]:
    """The records of a cases.jsonl and the line number of a torn last line (None if intact).

    Only the last line can be torn (an interrupted append); it is reported and left out so that
    its case runs again. A line elsewhere that does not parse is an error naming it."""
    if not path.exists():
        return [], None
    lines = path.read_text(encoding="utf-8").split("\n")
    complete, tail = lines[:-1], lines[-1]  # every finished record ends with "\n"
    records, torn = [], None
    for lineno, line in enumerate(complete, start=1):
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "case_key" not in rec:
                raise ValueError("not a case record (no case_key)")
        except ValueError as exc:
            if lineno == len(complete) and not tail:
                torn = lineno
                break
            raise ApexError(f"{path}:{lineno}: not a case record ({exc}); only a torn last line is rerun") from None
        records.append(rec)
    if tail:  # a last line without its newline: the append was cut
        torn = len(complete) + 1
    return records, torn


class CaseLog:
    """Append-only cases.jsonl: one JSON object per line, flushed and synced per record."""

    def __init__(self, path: Path, keep_lines: int | None = None) -> None:
        if keep_lines is not None:  # drop a torn tail so that the next record starts its own line
            kept = path.read_text(encoding="utf-8").split("\n")[:keep_lines]
            path.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
        self.path = path
        self._fh = path.open("a", encoding="utf-8")

    def append(self, record: dict[str, Any]) -> None:
        self._fh.write(json.dumps(record, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()
