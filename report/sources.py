"""What a folder holds, found by the files each step writes (docs/report.md, "What it reads").

* a training run: a folder with ``metrics.csv`` (and ``config.json``, ``eval.json``), as
  ``modn train`` writes it;
* a bundle: ``manifest.json`` with a ``format`` field (``modn export``), whose ``parity``
  block is the export's parity gate;
* a flight: a JSON object with ``simulation``, ``onboard`` and ``fleet`` (``modn fly --json``;
  ``modn demo`` writes it as ``flight/report.json``), and the decision logs ``drone<k>.jsonl``
  beside it;
* a benchmark: ``bench.json`` with ``runtimes`` (``modn bench --out``), and its ``bench.png``;
* a study: ``results.json`` with ``rows`` (``modn reproduce``), and the PNGs beside it;
* the machine: ``machine.json`` (``modn demo``; bench/machine.py measured it) or the
  ``machine`` block of ``bench.json``.

Every file is read as data (JSON, CSV); a file that exists but cannot be read is an
``InputError`` naming it, so a page never quietly leaves out what the user asked about.
"""
from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from mission.errors import InputError

#: folders never searched: checkpoints hold torch files, hidden folders are not outputs
SKIP_DIRS = {"checkpoints", "__pycache__"}
MAX_DEPTH = 4


@dataclass
class Run:
    dir: Path
    metrics: list[dict]
    config: dict | None
    eval: dict | None


@dataclass
class Flight:
    path: Path
    report: dict | None  # None: only the decision logs were found
    logs: dict[int, list[dict]]  # drone -> decision-log lines


@dataclass
class Holdings:
    root: Path
    runs: list[Run] = field(default_factory=list)
    bundles: list[tuple[Path, dict]] = field(default_factory=list)
    flights: list[Flight] = field(default_factory=list)
    benches: list[tuple[Path, dict, Path | None]] = field(default_factory=list)
    studies: list[tuple[Path, dict, list[Path]]] = field(default_factory=list)
    machines: list[tuple[Path, dict]] = field(default_factory=list)  # machine.json: measured facts of the host
    configs: list[dict] = field(default_factory=list)  # every run's config.json, a study's runs included

    def empty(self) -> bool:
        return not (self.runs or self.bundles or self.flights or self.benches or self.studies)


def read_json(path: Path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path} is not valid JSON ({exc})") from None


def read_object(path: Path) -> dict:
    """A JSON file of ours that must hold one object (config.json, eval.json)."""
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise InputError(f"{path} should hold a JSON object, found {type(doc).__name__}")
    return doc


def read_csv(path: Path) -> list[dict]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path} is not a readable CSV file ({exc})") from None


def read_jsonl(path: Path) -> list[dict]:
    out = []
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    for line in text.splitlines():
        try:
            doc = json.loads(line)
        except json.JSONDecodeError:
            continue  # a log cut short by a killed agent ends in a partial line; the rest still stands
        if isinstance(doc, dict):
            out.append(doc)
    return out


def _walk(root: Path):
    """Folders under root (root included) down to MAX_DEPTH, sorted, skipping SKIP_DIRS."""
    for here, dirs, _ in os.walk(root):
        depth = len(Path(here).relative_to(root).parts)
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.startswith(".") and depth < MAX_DEPTH)
        yield Path(here)


def _is_flight(doc) -> bool:
    return isinstance(doc, dict) and {"simulation", "onboard", "fleet"} <= set(doc)


def _flight_logs(folder: Path) -> dict[int, list[dict]]:
    logs = {}
    for p in sorted(folder.glob("drone*.jsonl")):
        stem = p.stem[len("drone"):]
        if stem.isdigit():
            logs[int(stem)] = read_jsonl(p)
    return logs


def find_holdings(root: str | os.PathLike) -> Holdings:
    root = Path(root)
    if not root.exists():
        raise InputError(f"{root} does not exist")
    if not root.is_dir():
        raise InputError(f"{root} is not a folder")
    h = Holdings(root)
    study_runs: list[Path] = []
    for d in _walk(root):
        if (d / "results.json").is_file():
            doc = read_json(d / "results.json")
            if isinstance(doc, dict) and isinstance(doc.get("rows"), list):
                h.studies.append((d, doc, sorted(p for p in d.glob("*.png") if not p.name.startswith("."))))
                study_runs.append(d / "runs")
        if (d / "metrics.csv").is_file():
            config = read_object(d / "config.json") if (d / "config.json").is_file() else None
            ev = read_object(d / "eval.json") if (d / "eval.json").is_file() else None
            h.runs.append(Run(d, read_csv(d / "metrics.csv"), config, ev))
            if isinstance(config, dict):
                h.configs.append(config)
        if (d / "manifest.json").is_file():
            m = read_json(d / "manifest.json")
            if isinstance(m, dict) and "format" in m:
                h.bundles.append((d, m))
        if (d / "bench.json").is_file():
            b = read_json(d / "bench.json")
            if isinstance(b, dict) and isinstance(b.get("runtimes"), dict):
                png = d / "bench.png"
                h.benches.append((d, b, png if png.is_file() else None))
        if (d / "machine.json").is_file():
            doc = read_json(d / "machine.json")
            if isinstance(doc, dict) and "cores" in doc:
                h.machines.append((d, doc))
        for p in sorted(d.glob("*.json")):
            if p.name in ("results.json", "config.json", "eval.json", "manifest.json", "bench.json", "machine.json"):
                continue
            try:
                if p.stat().st_size > 50_000_000:
                    continue
            except OSError:
                continue
            try:
                doc = read_json(p)
            except InputError:
                continue  # a JSON file of someone else's: only the names above are ours to judge
            if _is_flight(doc):
                h.flights.append(Flight(p, doc, _flight_logs(p.parent)))
        if not any(f.path.parent == d for f in h.flights) and any(d.glob("drone*.jsonl")):
            logs = _flight_logs(d)  # decision logs without a saved report: the picture still tells
            if logs:
                h.flights.append(Flight(d, None, logs))
    # a study's own runs are summed up by its table and plots, not one section each
    h.runs = [r for r in h.runs if not any(s in r.dir.parents for s in study_runs)]
    return h
