"""The fixed reference that trajectory and joint efficiency divide by: the scripted oracle's own paths.

[LIBERO-LQ] A.4 defines the efficiencies relative to the shortest successful trial of a task; within one run
that makes a cell with a single success score 1.00, so the column cannot rank policies across runs. Here
every run divides by the same stored numbers instead::

    path_efficiency  = L_ref / L        L: the episode's end-effector path length (m)
    joint_efficiency = R_ref / R        R: its total arm-joint rotation (rad)

for successful episodes (None for failures). ``L_ref`` / ``R_ref`` are the scripted oracle's
(``--policy oracle``, ``eval/oracle/``) on the same task: on the same init state for a run on LIBERO's fixed
init states (``init: fixed``), else — sampled scenes, or an init state the oracle failed — the median over the
oracle's successful init states of the task. 1 means as short as the oracle, above 1 shorter than it.

The table lives in ``eval/references/oracle_paths.json`` with its provenance (the oracle run's command,
commit, date, execution and seed); metrics.json records which file (its SHA-256) and provenance its
efficiencies used, the basis, and the tasks without a reference (their efficiencies are null). The SHA-256
is that of the document's canonical JSON (sorted keys), so it names the numbers, not the file's formatting.
Rebuild it from a finished oracle run over the fixed init states::

    OMP_NUM_THREADS=1 wam-eval run --policy oracle --trials 50 --workers 2 --execution sync:1 \\
        --out runs/eval/oracle_reference
    python -m eval.efficiency_reference runs/eval/oracle_reference --command "<the command above>"
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import statistics
import subprocess
from functools import cache
from pathlib import Path

from wam.core.fileio import write_json_atomic

REFERENCE_FILE = Path(__file__).parent / "references" / "oracle_paths.json"
#: The two episode metrics a reference exists for, and the efficiency each one gives.
SOURCES = {"path_length": "path_efficiency", "joint_rotation": "joint_efficiency"}


class EfficiencyReference:
    """The oracle's per-init-state and per-task (median) path length and joint rotation.

    ``tasks[suite][task_id] = {"median": {metric: value}, "init_states": {trial: {metric: value}}, ...}``.
    """

    def __init__(self, doc: dict, path: Path | None = None):
        if "tasks" not in doc or "provenance" not in doc:
            raise ValueError(f"{path or 'efficiency reference'}: needs 'tasks' and 'provenance' keys")
        self.doc = doc
        self.path = path
        self.sha256 = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    @classmethod
    def load(cls, path: str | Path = REFERENCE_FILE) -> EfficiencyReference:
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(
                f"no efficiency reference at {path} (module eval.efficiency_reference)"
            ) from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        return cls(doc, path)

    def task(self, suite: str, task_id: int) -> dict | None:
        return self.doc["tasks"].get(suite, {}).get(str(task_id))

    def value(self, suite: str, task_id: int, trial: int, init: str, metric: str) -> tuple[float | None, str]:
        """``(reference, basis)`` for one episode; basis ``init_state``, ``task_median`` or ``none``."""
        entry = self.task(suite, task_id)
        if entry is None:
            return None, "none"
        if init == "fixed":
            own = entry["init_states"].get(str(trial))
            if own is not None and own.get(metric) is not None:
                return float(own[metric]), "init_state"
        median = entry["median"].get(metric)
        return (None, "none") if median is None else (float(median), "task_median")

    def provenance(self) -> dict:
        """What metrics.json records about the reference it used."""
        name = str(self.path.relative_to(REFERENCE_FILE.parents[2])) if self._in_repo() else str(self.path)
        return {"file": name, "sha256": self.sha256, **self.doc["provenance"]}

    def _in_repo(self) -> bool:
        return self.path is not None and self.path.resolve().is_relative_to(
            REFERENCE_FILE.parents[2].resolve()
        )


@cache
def default_reference() -> EfficiencyReference:
    """The stored reference (:data:`REFERENCE_FILE`), read once per process."""
    return EfficiencyReference.load()


def efficiencies(
    episodes: list[dict], suite: str, task_id: int, init: str, reference: EfficiencyReference
) -> tuple[list[dict[str, float | None]], dict[str, int]]:
    """Per episode ``{path_efficiency, joint_efficiency}`` (None for a failure, an error or no reference) and
    the count of each basis used over the successful episodes."""
    out, bases = [], {}
    for e in episodes:
        q = e.get("quality")
        ok = e.get("error") is None and q is not None and bool(e["success"])
        row: dict[str, float | None] = {}
        for metric, name in SOURCES.items():
            v = q.get(metric) if ok else None
            if v is None or not math.isfinite(v) or v <= 0:
                row[name] = None
                continue
            ref, basis = reference.value(suite, task_id, int(e["trial"]), init, metric)
            row[name] = None if ref is None else ref / float(v)
            if metric == "path_length":
                bases[basis] = bases.get(basis, 0) + 1
        out.append(row)
    return out, bases


def build_reference(metrics: dict, command: str, commit: str | None = None) -> dict:
    """The reference document from an oracle run's metrics.json over LIBERO's fixed init states."""
    config = metrics["config"]
    if config.get("init", "fixed") != "fixed":
        raise ValueError(
            "the efficiency reference is built from a run on the fixed init states (init: fixed)"
        )
    if config.get("policy") != "oracle":
        raise ValueError(
            f"the efficiency reference is the scripted oracle's; this run's policy is "
            f"{config.get('policy')!r}"
        )
    tasks: dict[str, dict[str, dict]] = {}
    for suite, s in metrics["suites"].items():
        for task_id, t in s["tasks"].items():
            per_state = {}
            for e in t["episodes"]:
                q = e.get("quality")
                if e["success"] and e.get("error") is None and q is not None:
                    per_state[str(e["trial"])] = {m: round(float(q[m]), 5) for m in SOURCES}  # 10 µm, 10 µrad
            median = {
                m: (statistics.median(v[m] for v in per_state.values()) if per_state else None)
                for m in SOURCES
            }
            tasks.setdefault(suite, {})[task_id] = {
                "name": t["name"],
                "n_episodes": t["n_episodes"],
                "n_success": len(per_state),
                "median": median,
                "init_states": per_state,
            }
    provenance = {
        "policy": "oracle",
        "execution": config.get("execution"),
        "seed": config.get("seed"),
        "init": "fixed",
        "command": command,
        "commit": commit,
        "date": datetime.date.today().isoformat(),
        "versions": config.get("versions", {}),
    }
    return {"provenance": provenance, "tasks": tasks}


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


def main(argv: list[str] | None = None) -> int:
    from eval.runner import load_metrics

    p = argparse.ArgumentParser(description="build the efficiency reference from a finished oracle run")
    p.add_argument("run", help="the oracle run folder (or its metrics.json)")
    p.add_argument("--command", required=True, help="the wam-eval command that made the run (provenance)")
    p.add_argument("--commit", default=None, help="the commit the run was made at (default: HEAD)")
    p.add_argument("--out", default=str(REFERENCE_FILE))
    args = p.parse_args(argv)
    doc = build_reference(load_metrics(args.run), args.command, args.commit or _git_commit())
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, doc, indent=1)
    n = sum(len(t) for t in doc["tasks"].values())
    print(f"wrote {args.out}: {n} tasks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
