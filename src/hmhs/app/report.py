"""``hmhs report DIR``: one self-contained HTML page for a run, campaign or falsification folder.

The page embeds every PNG of the folder as base64, the metrics as tables, the parameters and the
provenance file (``provenance.json``) when present; it loads nothing from the network and runs no
script, so it reads the same offline, attached to a mail or archived with the paper.

Kinds of folder (recognised by the files they hold, several may be present):

- ``summary.json`` (``hmhs run``): the run's scalars, its nested results, its parameters;
- ``metrics.json`` (``hmhs evaluate``): the comparison table, the ordering with its paired
  intervals, the campaign settings and model parameters;
- ``falsification.json`` (``hmhs falsify``): one row per search.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hmhs.errors import ConfigError, field_error

#: The result files a report folder may hold, and what produces them.
KINDS: dict[str, str] = {
    "summary.json": "run (hmhs run)",
    "metrics.json": "campaign (hmhs evaluate)",
    "falsification.json": "falsification (hmhs falsify)",
}
PROVENANCE = "provenance.json"
REPORT_NAME = "report.html"

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto;
       max-width: 75em; padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .92em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .9em; color: #555; } pre { background: #f7f7f7; padding: .8em; overflow-x: auto; }
.note { color: #555; font-size: .92em; }
"""


#: Caps on what a report reads (bytes): one result JSON file, one PNG, all PNGs together; and
#: the nesting depth of a JSON file (the writers of hmhs nest a few levels).
MAX_JSON_BYTES = 64 << 20
MAX_PNG_BYTES = 16 << 20
MAX_FIGURE_BYTES = 64 << 20
MAX_JSON_DEPTH = 32
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _depth(v: Any, limit: int) -> int:
    """Nesting depth of a parsed JSON value, stopping once ``limit`` is passed (no recursion)."""
    deepest, stack = 0, [(v, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            return deepest
        if isinstance(node, dict):
            stack += [(x, d + 1) for x in node.values()]
        elif isinstance(node, list):
            stack += [(x, d + 1) for x in node]
    return deepest


def _read_json(path: Path) -> Any:
    """A result file: a regular file (no link, FIFO or device) of at most MAX_JSON_BYTES holding a
    JSON object nested at most MAX_JSON_DEPTH deep; anything else is one line."""
    from hmhs.safeio import read_regular

    raw = read_regular(path, limit=MAX_JSON_BYTES, field="DIR")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise field_error(ConfigError, "DIR", f"{path.name} is not UTF-8 text ({exc.reason})",
                          str(path)) from None
    except json.JSONDecodeError as exc:
        raise field_error(ConfigError, "DIR", f"{path.name} is not valid JSON ({exc.msg}, line "
                          f"{exc.lineno})", str(path)) from None
    except (ValueError, RecursionError) as exc:  # digit limit of int(), nesting beyond the stack
        raise field_error(ConfigError, "DIR", f"{path.name} is not usable JSON "
                          f"({type(exc).__name__}: {' '.join(str(exc).split())[:80]})", str(path)) from None
    if not isinstance(data, dict):
        raise field_error(ConfigError, "DIR", f"{path.name} must hold a JSON object (got a "
                          f"{type(data).__name__})", str(path))
    if _depth(data, MAX_JSON_DEPTH) > MAX_JSON_DEPTH:
        raise field_error(ConfigError, "DIR", f"{path.name} is nested deeper than {MAX_JSON_DEPTH} "
                          "levels", str(path))
    return data


def find_results(folder: str | Path) -> dict[str, Any]:
    """The result files of ``folder`` (parsed), keyed by file name; checks the folder first.

    A result file must be a regular file inside the folder (not a symbolic link, FIFO or device),
    within :data:`MAX_JSON_BYTES`, holding a JSON object at most :data:`MAX_JSON_DEPTH` deep.

    Raises
    ------
    ConfigError
        ``folder`` is not a readable folder, holds none of :data:`KINDS`, or a result file that
        breaks the rules above (one line naming it).
    """
    root = Path(folder)
    if not root.is_dir():
        raise field_error(ConfigError, "DIR", "must be an existing folder", str(root))
    found = {name: _read_json(root / name) for name in (*KINDS, PROVENANCE)
             if os.path.lexists(root / name)}
    if not set(found) & set(KINDS) and command_of(found) not in COMMAND_KINDS:
        raise field_error(ConfigError, "DIR", f"holds none of {list(KINDS)} and no provenance.json "
                          "of an hmhs command (not a result folder)", str(root))
    return found


#: What a folder holds by the command that wrote it (provenance.json ``command``), where its
#: files differ from ``hmhs run`` / ``evaluate`` / ``falsify``'s.
COMMAND_KINDS: dict[str, str] = {
    "shield evaluate": "shield campaign (hmhs shield evaluate)",
    "sumo evaluate": "SUMO campaign (hmhs sumo evaluate)",
    "sumo run": "SUMO episode (hmhs sumo run)",
    "figure": "paper figure (hmhs figure)",
}


def command_of(found: Mapping[str, Any]) -> str | None:
    """The hmhs command named by the folder's provenance (``None`` if none is readable)."""
    prov = found.get(PROVENANCE)
    cmd = prov.get("command") if isinstance(prov, Mapping) else None
    return cmd if isinstance(cmd, str) else None


def _other_section(kind: str, data: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """A shield or SUMO result: per variant (the file's top-level tables) its fields, plain."""
    parts = [f"<h2>{_esc(kind[:1].upper() + kind[1:])}</h2>"]
    tables = {k: v for k, v in data.items() if isinstance(v, Mapping)}
    scalars = {k: v for k, v in data.items() if not isinstance(v, Mapping)}
    for k, v in tables.items():
        parts += [f"<h3>{_esc(k)}</h3>", _kv(v)]
    return parts, (["<h2>Settings</h2>", _kv(scalars)] if scalars else [])


#: Characters that start a new line for some reader (str.splitlines: Python's .pth files,
#: editors): written as character references, so no value of a result file starts a line.
_LINE_BREAKS = {ord(c): f"&#{ord(c)};" for c in "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"}


def _esc(v: Any) -> str:
    return html.escape(str(v), quote=True).translate(_LINE_BREAKS)


def _unbroken(v: Any) -> Any:
    """``v`` with every line separator inside its strings (keys too) replaced by a space."""
    if isinstance(v, str):
        return v.translate(_SPACES)
    if isinstance(v, dict):
        return {_unbroken(k): _unbroken(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_unbroken(x) for x in v]
    return v


_SPACES = {c: " " for c in _LINE_BREAKS}


def _pre(text: str) -> str:
    """``text`` (lines of our own) for a <pre> block: every line escaped, joined by newlines."""
    return "\n".join(_esc(line) for line in text.split("\n"))


def _num(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else "-"


def _cell(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return f"<td>{_esc('-' if v is None else v)}</td>"
    if isinstance(v, int):
        return f'<td class="num">{v}</td>'
    if isinstance(v, float):
        return f'<td class="num">{v:.6g}</td>' if math.isfinite(v) else f"<td>{_esc(v)}</td>"
    if isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                            for x in v) and len(v) <= 8:
        return "<td>[" + ", ".join(_esc(f"{x:.6g}") for x in v) + "]</td>"
    if isinstance(v, (dict, list, tuple)):
        return f"<td><code>{_esc(json.dumps(v, separators=(', ', ': ')))}</code></td>"
    return f"<td>{_esc(v)}</td>"


def _table(rows: list[list[Any]], header: bool = True) -> str:
    out = ["<table>"]
    for i, r in enumerate(rows):
        if header and i == 0:
            out.append("<tr>" + "".join(f"<th>{_esc(c)}</th>" for c in r) + "</tr>")
        else:
            out.append("<tr>" + "".join(_cell(c) for c in r) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _flat(d: Mapping[str, Any], prefix: str = "") -> list[list[Any]]:
    """Key/value rows of a nested mapping (dotted keys; lists kept whole)."""
    rows: list[list[Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            rows += _flat(v, key + ".")
        else:
            rows.append([key, v])
    return rows


#: Plain-word labels with units for the fields hmhs's result files hold (keys not listed are
#: shown as stored).
FIELD_LABELS: dict[str, str] = {
    "episodes": "episodes", "steps": "steps", "dt": "sampling period dt (s)",
    "duration": "simulated time (s)", "seed": "seed", "supervised": "supervised",
    "collision": "collision", "collisions": "episodes with a collision",
    "overrides": "overridden steps",
    "min_separation": "minimum separation to the conflict (m; < 0: both inside, a collision)",
    "initially_safe": "started outside the capture set", "collision_time": "collision time (s)",
    "estimate_switch_times": "estimate first held at (s)",
    "mode_switch_times": "hidden mode switches at (s)",
    "final_state": "final state (positions m, speeds m/s)",
    "conflict_times": "in / out of the conflict interval (s)",
    "near_miss_margin": "near-miss margin (m)", "figures": "figures",
    "initial_state": "initial state (positions m, speeds m/s)", "desired_input": "driver's input (m/s²)",
    "L1": "L1: vehicle 1's conflict interval starts (m)", "U1": "U1: vehicle 1's conflict interval ends (m)",
    "L2": "L2: vehicle 2's conflict interval starts (m)", "U2": "U2: vehicle 2's conflict interval ends (m)",
    "u_low": "u_low: lowest input (m/s²)", "u_high": "u_high: highest input (m/s²)",
    "d_bar": "d̄: disturbance bound (m/s²)", "beta_a": "β_a: mode a's acceleration (m/s²)",
    "beta_c": "β_c: mode c's acceleration (m/s²)", "beta_b": "β_b: mode b's acceleration (m/s²)",
    "k1": "k1: input gain", "k2": "k2: drag (1/m)", "k3": "k3: rolling resistance (m/s²)",
    "vmin": "vmin: lowest speed (m/s)", "vmax": "vmax: highest speed (m/s)",
    "window": "detection window (s)", "crossing_time": "crossing time (s)",
    "override_steps": "overridden steps", "mean_abs_correction": "mean |u − u_d| (m/s²)",
}


def _label(key: str) -> str:
    """``a.b.c`` with its last part in plain words and units where known."""
    head, _, last = key.rpartition(".")
    word = FIELD_LABELS.get(last, last)
    return f"{head.replace('.', ' › ')} › {word}" if head else word


def _kv(d: Mapping[str, Any]) -> str:
    return _table([["field", "value"], *[[_label(k), v] for k, v in _flat(d)]])


def _figures(root: Path) -> tuple[list[str], list[str]]:
    """The PNG figures of ``root`` as <figure> elements, and what was left out (with why).

    Only regular files directly in the folder (no symbolic link, FIFO or device, resolved path
    inside the folder) that start with the PNG signature, each within :data:`MAX_PNG_BYTES` and
    all within :data:`MAX_FIGURE_BYTES`, are embedded.
    """
    from hmhs.safeio import read_regular

    out: list[str] = []
    left: list[str] = []
    total = 0
    inside = root.resolve()
    names = sorted(e.name for e in os.scandir(root) if e.name.endswith(".png"))
    for name in names:
        png = root / name
        try:
            st = os.lstat(png)
            if stat.S_ISLNK(st.st_mode) or not stat.S_ISREG(st.st_mode):
                left.append(f"{name} (not a regular file)")
                continue
            if png.resolve().parent != inside:
                left.append(f"{name} (outside the folder)")
                continue
            if st.st_size > MAX_PNG_BYTES or total + st.st_size > MAX_FIGURE_BYTES:
                left.append(f"{name} ({st.st_size} bytes: over the cap of "
                            f"{MAX_PNG_BYTES if st.st_size > MAX_PNG_BYTES else MAX_FIGURE_BYTES} bytes)")
                continue
            raw = read_regular(png, limit=MAX_PNG_BYTES, field="DIR")
        except (OSError, ConfigError) as exc:
            left.append(f"{name} (unreadable: {type(exc).__name__})")
            continue
        if not raw.startswith(_PNG_MAGIC):
            left.append(f"{name} (not a PNG file)")
            continue
        total += len(raw)
        data = base64.b64encode(raw).decode("ascii")
        out.append(f'<figure><img alt="{_esc(png.stem)}" src="data:image/png;base64,{data}">'
                   f"<figcaption>{_esc(png.name)}</figcaption></figure>")
    return out, left


def _run_section(s: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    scalars = {k: v for k, v in s.items() if not isinstance(v, (dict, list)) and k != "params"}
    nested = {k: v for k, v in s.items() if isinstance(v, dict) and k != "params"}
    parts = ["<h2>Run summary</h2>"]
    if {"collision", "overrides", "min_separation"} <= s.keys():  # the run in one sentence
        alone = s.get("without_supervisor") or {}
        line = (f"{'COLLISION' if s['collision'] else 'No collision'}, {s['overrides']} overrides, "
                f"minimum separation {_num(s['min_separation'])} m")
        if "collision" in alone:
            line += (f"; without the supervisor: {'collision' if alone['collision'] else 'no collision'}"
                     f" (minimum separation {_num(alone.get('min_separation'))} m)")
        parts.append(f"<p><strong>{_esc(line)}.</strong></p>")
    parts.append(_kv(scalars))
    for k, v in nested.items():
        parts += [f"<h3>{_esc(_label(k))}</h3>", _kv(v)]
    lists = {k: v for k, v in s.items() if isinstance(v, list)}
    if lists:
        parts += ["<h3>other fields</h3>", _kv(lists)]
    params = ["<h2>Run parameters</h2>", _kv(s["params"])] if isinstance(s.get("params"), Mapping) else []
    return parts, params


def _campaign_section(m: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    from hmhs.app import campaign_report

    camp = dict(m.get("campaign", {}))
    parts = ["<h2>Campaign: supervisors on the same episodes</h2>"]
    try:
        parts.append(_table(campaign_report.campaign_rows(m)))
    except (KeyError, TypeError):  # a metrics file of another layout: its fields, unformatted
        parts.append(_kv(m.get("supervisors", {})))
    # line breaks inside the file's strings become spaces first; the breaks left are the
    # wrapping of restrictiveness_lines (each followed by its indentation), kept as such
    lines = campaign_report.restrictiveness_lines(_unbroken(m)) if "restrictiveness_order" in m else []
    if lines:
        parts.append("<pre>" + "\n".join(_pre(x) for x in lines) + "</pre>")
    parts.append('<p class="note">P(coll) 95% UB: one-sided Clopper–Pearson bound on the collision '
                 "rate from starts outside the capture set; episodes overridden: share with its 95 % "
                 "Wilson interval; orderings: paired bootstrap intervals over the same episodes.</p>")
    checks = m.get("ordering_checks") or {}
    if checks:
        rows = [["claim", "status", "mean difference", "95 % CI", "episodes"]]
        rows += [[k, c.get("status"), c.get("mean_difference"), c.get("ci"), c.get("episodes")]
                 for k, c in checks.items() if isinstance(c, Mapping)]
        parts += ["<h3>Ordering checks</h3>", _table(rows)]
    params = camp.pop("params", None)
    dist = camp.pop("distribution", None)
    camp.pop("chunk_seeds", None)
    camp.pop("chunk_seconds", None)
    settings = ["<h2>Campaign settings</h2>", _kv(camp)]
    if isinstance(dist, Mapping):
        settings += ["<h3>Episode distribution</h3>", _kv(dist)]
    if isinstance(params, Mapping):
        settings += ["<h3>Model parameters</h3>", _kv(params)]
    extra = {k: v for k, v in m.items() if k not in ("campaign", "supervisors", "restrictiveness_order",
                                                     "restrictiveness", "ordering_checks")}
    if extra:
        settings += ["<h3>other fields</h3>", _kv(extra)]
    return parts, settings


def _falsification_section(f: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    from hmhs.app import campaign_report

    results = f.get("results", [])
    parts = [f"<h2>Falsification (seed {_esc(f.get('seed', '-'))})</h2>"]
    try:
        parts.append(_table(campaign_report.falsification_rows(results)))
    except (KeyError, TypeError):
        parts.append(_kv({str(i): r for i, r in enumerate(results)}))
    parts.append('<p class="note">Rows with d scale &gt; 1 (and the driver alone, none) are negative '
                 "controls: they are expected to find a collision.</p>")
    settings = []
    if results and isinstance(results[0], Mapping):
        budget = {k: results[0].get(k) for k in ("horizon", "segments", "budget") if k in results[0]}
        settings = ["<h2>Falsification settings</h2>", _kv(budget)]
    return parts, settings


def render(folder: str | Path) -> str:
    """The HTML page of a result folder, as a string (see the module docstring).

    Raises
    ------
    ConfigError
        Not a result folder, or a result file is not valid JSON.
    """
    from hmhs import __version__

    root = Path(folder)
    found = find_results(root)
    command = command_of(found)
    special = COMMAND_KINDS.get(command or "")
    kinds = [special] if special else [KINDS[k] for k in KINDS if k in found]
    title = f"hmhs report: {root.resolve().name}"
    body = [f"<h1>{_esc(title)}</h1>",
            f'<p class="note">Folder <code>{_esc(root.resolve())}</code>: {_esc(", ".join(kinds))}. '
            f"Written by hmhs {_esc(__version__)}; self-contained (figures embedded, no network).</p>"]
    # results first, then the figures, then what produced them (settings, parameters, provenance)
    settings: list[str] = []
    for name, section in (("summary.json", _run_section), ("metrics.json", _campaign_section),
                          ("falsification.json", _falsification_section)):
        if name in found and special:  # not the intersection's layout: no campaign footnotes
            results, params = _other_section(special, found[name])
            body += results
            settings += params
        elif name in found:
            try:
                results, params = section(found[name])
            except (KeyError, TypeError, AttributeError, ValueError, IndexError):
                # fields of another layout or type: shown as they are, unformatted
                results, params = [f"<h2>{_esc(KINDS[name])}</h2>",
                                   '<p class="note">Fields of an unexpected layout, shown as '
                                   "stored.</p>", _kv(found[name])], []
            body += results
            settings += params
    figs, left = _figures(root)
    body += ["<h2>Figures</h2>", *(figs or ['<p class="note">No PNG figures in this folder.</p>'])]
    if left:
        body.append(f'<p class="note">Left out: {_esc(", ".join(left))}.</p>')
    body += settings
    body.append("<h2>Provenance</h2>")
    if PROVENANCE in found:
        prov = found[PROVENANCE]
        body.append(_kv(prov) if isinstance(prov, Mapping)
                    else f"<pre>{_pre(json.dumps(prov, indent=2))}</pre>")
    else:
        body.append(f'<p class="note">No {PROVENANCE} in this folder.</p>')
    for name in KINDS:
        if name in found:
            body.append(f"<details><summary>{_esc(name)} (raw)</summary><pre>"
                        f"{_pre(json.dumps(found[name], indent=2))}</pre></details>")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            + "\n".join(body) + "\n</body>\n</html>\n")


def check_output(folder: str | Path, out: str | Path | None) -> Path:
    """The page's path (default ``DIR/report.html``), checked writable before any work
    (:func:`hmhs.app.output.output_file`; an existing page is overwritten)."""
    from hmhs.app.output import output_file
    from hmhs.safeio import check_target

    target = Path(out) if out is not None else Path(folder) / REPORT_NAME
    check_target(target, "--out", ConfigError)  # an existing link, FIFO or device: refused
    return output_file(target, "--out", force=True)


def write_report(folder: str | Path, out: str | Path | None = None) -> Path:
    """Write the page of ``folder`` to ``out`` (default ``DIR/report.html``); return its path."""
    find_results(folder)  # bad folder: one line before anything is written
    target = check_output(folder, out)
    page = render(folder)
    from hmhs.app.output import write_file

    return write_file(target, page, "--out")  # a new file renamed onto the target: never through a link
