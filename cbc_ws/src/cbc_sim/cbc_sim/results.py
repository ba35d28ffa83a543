"""Benchmark results: one markdown table, the same figures as JSON, PNG plots, per benchmark.

Every `cbc bench NAME` writes results/<NAME>/ (or --results DIR): NAME.md, NAME.json
and its plots, with the machine it ran on, so figures quoted in notes can be traced.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
from pathlib import Path


def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).resolve().parent, timeout=5).stdout.strip()
    except Exception:
        commit = ""
    mem_gib = None
    try:
        mem_gib = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem_gib, "python": platform.python_version(),
            "machine": platform.machine(), "date": _dt.datetime.now().isoformat(timespec="seconds"),
            "git_commit": commit}


def markdown_table(header: list, rows: list) -> str:
    def fmt(x):
        if isinstance(x, float):
            return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.0f}"
        return str(x)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def results_dir(name: str, base: Path | str | None = None) -> Path:
    root = Path(base) if base else Path(os.environ.get("CBC_RESULTS", Path(os.environ.get("CBC_ROOT", ".")) / "results"))
    out = root / name
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_results(name: str, title: str, sections: list, figures: dict, base: Path | str | None = None,
                  notes: str = "") -> Path:
    """sections: list of (heading, header, rows); figures: JSON-able dict of every number.

    Prints the tables and writes NAME.md and NAME.json; returns the directory.
    """
    out = results_dir(name, base)
    info = machine_info()
    md = [f"# {title}", "",
          f"Machine: {info['cpu']}, {info['cores']} cores, {info['memory_gib']} GiB; Python {info['python']}; "
          f"commit {info['git_commit'] or 'unknown'}; {info['date']}.", ""]
    for heading, header, rows in sections:
        table = markdown_table(header, rows)
        md += [f"## {heading}", "", table, ""]
        print(f"\n{heading}\n{table}")
    if notes:
        md += [notes, ""]
    pngs = sorted(p.name for p in out.glob("*.png"))
    md += [f"![{p}]({p})" for p in pngs]
    (out / f"{name}.md").write_text("\n".join(md) + "\n")
    (out / f"{name}.json").write_text(json.dumps({"title": title, "machine": info, "figures": figures},
                                                 indent=2, sort_keys=True, default=float) + "\n")
    print(f"\nresults written to {out}")
    return out
