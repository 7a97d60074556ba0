#!/usr/bin/env python3
"""Figures for a perron simulation run.

Usage (as called by the perron CLI):

    /usr/bin/python3 python/perron_plot.py --timeseries DIR/timeseries.csv \
        --summary DIR/summary.json --out-dir DIR/figures

Writes, atomically, into the output directory:

    voltage_reactive.png / .svg   top: V_i(t) with dashed targets kappa_i V^r,
                                  bottom: Q_i(t)
    soc_power.png / .svg          top: E_i(t), bottom: P_i(t)

Input contract
--------------
timeseries.csv   header ``time,V[id]...,Q[id]...,Vn[id]...,E[id]...,P[id]...``;
                 ids are arbitrary strings without commas, the agents are those
                 with a V column (in header order); each of them must also have
                 Q, E and P columns.  Vn columns and columns of any other form
                 are accepted and not plotted.  One row per output time.
summary.json     object with required ``scenario`` (string), ``agents`` (list of
                 ids), ``voltage.target`` (one number or null per agent, same
                 order as ``agents``) and ``events`` (list of
                 ``{"time": t, "kind": "load"|"reference", "agent": id|null}``);
                 all other fields are optional and ignored here.

``--quiet`` suppresses warnings (matplotlib's, e.g. a glyph missing from the
font); without it each warning is one line ``perron: warning: ...``.

Errors print one line ``perron: error: ...`` on stderr and exit with status 2;
no figure is written unless both inputs are valid.  The output is byte-for-byte
reproducible for the same input and the same matplotlib installation.
"""

import argparse
import csv
import json
import math
import os
import re
import sys
import tempfile

PROG = "perron"
EXIT_ERROR = 2
GROUPS = ("V", "Q", "Vn", "E", "P")
REQUIRED_GROUPS = ("V", "Q", "E", "P")
COLUMN_RE = re.compile(r"^(Vn|V|Q|E|P)\[(.+)\]$", re.DOTALL)
MAX_LEGEND_AGENTS = 12       # all agents are listed up to this many ...
SHOWN_WHEN_TRUNCATED = 10    # ... otherwise the first 10 and a "+k more" entry
EVENT_STYLE = {
    "load": {"label": "load step", "color": "0.45", "linestyle": (0, (1, 1.5))},
    "reference": {"label": "reference change", "color": "black",
                  "linestyle": (0, (1, 4))},
}
# Faults and recoveries of agent-level runs (issue 8).
for _kind in ("link_down", "agent_leave", "leader_fail"):
    EVENT_STYLE[_kind] = {"label": "fault", "color": "tab:red", "linestyle": "--"}
for _kind in ("link_up", "agent_join", "leader_failover"):
    EVENT_STYLE[_kind] = {"label": "recovery", "color": "tab:green", "linestyle": "--"}
OTHER_EVENT_STYLE = {"label": "event", "color": "0.7", "linestyle": ":"}
SVG_HASHSALT = "perron"


class InputError(Exception):
    """An error to report as ``perron: error: [FILE: ]message``."""

    def __init__(self, message, path=None):
        super().__init__(message)
        self.path = path

    def __str__(self):
        msg = self.args[0]
        return f"{self.path}: {msg}" if self.path else msg


def fail(message):
    message = " ".join(str(message).split())  # exactly one line
    sys.stderr.write(f"{PROG}: error: {message}\n")
    sys.stderr.flush()
    sys.exit(EXIT_ERROR)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, no usage dump
        fail(message)


def parse_args(argv):
    p = _Parser(prog="perron_plot.py", description="Plot a perron run.")
    p.add_argument("--timeseries", required=True, help="timeseries.csv")
    p.add_argument("--summary", required=True, help="summary.json")
    p.add_argument("--out-dir", required=True, help="output directory")
    p.add_argument("--quiet", action="store_true",
                   help="no warnings (matplotlib's included) on stderr")
    return p.parse_args(argv)


def _one_line_warning(message, category, filename, lineno, line=None):
    """Warnings as one line ``perron: warning: Category: message`` (no source line)."""
    text = " ".join(str(message).split())
    return f"{PROG}: warning: {category.__name__}: {text}\n"


def configure_warnings(quiet):
    """One line per warning; none at all with --quiet (warnings module and logging)."""
    import logging
    import warnings
    if quiet:
        warnings.simplefilter("ignore")
        logging.disable(logging.WARNING)
    else:
        warnings.formatwarning = _one_line_warning


# ----------------------------------------------------------------------------
# Input

class Series:
    """Parsed timeseries: time vector and, per group, {agent id: column index}."""

    def __init__(self, agents, time, columns, data):
        self.agents = agents          # ids in header order of the V columns
        self.time = time              # list of float
        self.columns = columns        # {group: {id: column}}
        self.data = data              # list of columns (lists of float)

    def values(self, group, agent):
        return self.data[self.columns[group][agent]]


def _open_text(path):
    try:
        return open(path, "r", encoding="utf-8-sig", newline="")
    except FileNotFoundError:
        raise InputError("no such file", path)
    except IsADirectoryError:
        raise InputError("is a directory", path)
    except OSError as exc:
        raise InputError(exc.strerror or str(exc), path)


def read_timeseries(path):
    with _open_text(path) as fh:
        try:
            reader = csv.reader(fh, strict=True)
            try:
                header = next(reader)
            except StopIteration:
                raise InputError("empty file (no header)", path)
            header = [h.strip() for h in header]
            if not header or header[0] != "time":
                raise InputError("first column must be 'time'", path)
            columns = {g: {} for g in GROUPS}
            agents = []
            for col, name in enumerate(header[1:], start=1):
                m = COLUMN_RE.match(name)
                if not m:
                    continue
                group, agent = m.group(1), m.group(2)
                if agent in columns[group]:
                    raise InputError(f"duplicate column '{name}'", path)
                columns[group][agent] = col
                if group == "V":
                    agents.append(agent)
            if not agents:
                raise InputError("no V[id] columns", path)
            for group in GROUPS:
                for agent in columns[group]:
                    if agent not in columns["V"]:
                        raise InputError(f"column '{group}[{agent}]' has no matching "
                                         f"'V[{agent}]'", path)
            for group in REQUIRED_GROUPS:
                missing = [a for a in agents if a not in columns[group]]
                if len(missing) == len(agents):
                    raise InputError(f"missing {group}[id] columns", path)
                if missing:
                    raise InputError(f"missing column '{group}[{missing[0]}]'", path)

            width = len(header)
            data = [[] for _ in range(width)]
            for row in reader:
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue  # blank line
                line = reader.line_num
                if len(row) != width:
                    raise InputError(f"line {line}: expected {width} fields, "
                                     f"got {len(row)}", path)
                for col, text in enumerate(row):
                    try:
                        data[col].append(float(text))
                    except ValueError:
                        raise InputError(f"line {line}, column '{header[col]}': "
                                         f"not a number: {text.strip()[:40]!r}", path)
                if not math.isfinite(data[0][-1]):
                    raise InputError(f"line {line}: time is not finite", path)
        except csv.Error as exc:
            raise InputError(f"line {reader.line_num}: {exc}", path)
        except UnicodeDecodeError:
            raise InputError("not UTF-8 text", path)
    if not data[0]:
        raise InputError("no data rows", path)
    return Series(agents, data[0], columns, data)


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def read_summary(path):
    with _open_text(path) as fh:
        try:
            doc = json.load(fh)
        except json.JSONDecodeError as exc:
            raise InputError(f"invalid JSON: {exc.msg} (line {exc.lineno}, "
                             f"column {exc.colno})", path)
        except UnicodeDecodeError:
            raise InputError("not UTF-8 text", path)
    if not isinstance(doc, dict):
        raise InputError("top level must be a JSON object", path)
    scenario = doc.get("scenario")
    if not isinstance(scenario, str):
        raise InputError("'scenario' must be a string", path)
    agents = doc.get("agents")
    if not isinstance(agents, list) or not all(isinstance(a, str) for a in agents):
        raise InputError("'agents' must be a list of strings", path)
    voltage = doc.get("voltage")
    target = voltage.get("target") if isinstance(voltage, dict) else None
    if not isinstance(target, list):
        raise InputError("'voltage.target' must be a list", path)
    if len(target) != len(agents):
        raise InputError(f"'voltage.target' has {len(target)} entries, "
                         f"'agents' has {len(agents)}", path)
    for x in target:
        if x is not None and not _is_number(x):
            raise InputError("'voltage.target' entries must be numbers or null", path)
    events = doc.get("events")
    if not isinstance(events, list):
        raise InputError("'events' must be a list", path)
    parsed_events = []
    for k, ev in enumerate(events):
        if not isinstance(ev, dict) or not _is_number(ev.get("time")):
            raise InputError(f"events[{k}] must be an object with a numeric 'time'", path)
        kind = ev.get("kind")
        parsed_events.append((float(ev["time"]), kind if isinstance(kind, str) else ""))
    return {
        "scenario": scenario,
        "targets": {a: t for a, t in zip(agents, target)},
        "events": parsed_events,
        "reference_voltage": doc.get("reference_voltage"),
    }


# ----------------------------------------------------------------------------
# Plotting

def _escape(text):
    """Plain text for matplotlib: no mathtext interpretation of '$'."""
    return text.replace("$", r"\$")


def _colors(n, mpl):
    if n <= 10:
        cmap = mpl.colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    if n <= 20:
        cmap = mpl.colormaps["tab20"]
        return [cmap(i) for i in range(n)]
    cmap = mpl.colormaps["turbo"]
    return [cmap(0.05 + 0.9 * i / (n - 1)) for i in range(n)]


def _agent_handles(agents, lines, Line2D):
    if len(agents) <= MAX_LEGEND_AGENTS:
        return list(lines), [_escape(a) for a in agents]
    k = SHOWN_WHEN_TRUNCATED
    handles = list(lines[:k])
    labels = [_escape(a) for a in agents[:k]]
    handles.append(Line2D([], [], linestyle="none"))
    labels.append(f"+{len(agents) - k} more agents")
    return handles, labels


def _draw_events(axes, events, t_min, t_max, Line2D):
    """Vertical dotted lines; returns legend handles/labels, one per kind."""
    handles, labels, seen = [], [], set()
    for t, kind in sorted(events):
        if not (t_min <= t <= t_max):
            continue
        style = EVENT_STYLE.get(kind, OTHER_EVENT_STYLE)
        for ax in axes:
            ax.axvline(t, linestyle=style["linestyle"], linewidth=0.9,
                       color=style["color"], zorder=1)
        if style["label"] not in seen:
            seen.add(style["label"])
            handles.append(Line2D([], [], linestyle=style["linestyle"],
                                  linewidth=0.9, color=style["color"]))
            labels.append(style["label"])
    return handles, labels


def _figure(series, summary, mpl, top, bottom, targets):
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    (g_top, y_top), (g_bot, y_bot) = top, bottom
    agents = series.agents
    colors = _colors(len(agents), mpl)
    fig = Figure(figsize=(8.0, 5.6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = series.time
    lines = []
    for agent, color in zip(agents, colors):
        (line,) = ax1.plot(t, series.values(g_top, agent), color=color,
                           linewidth=1.2, zorder=3)
        lines.append(line)
        ax2.plot(t, series.values(g_bot, agent), color=color, linewidth=1.2, zorder=3)
    extra_h, extra_l = [], []
    if targets:
        drawn = False
        for agent, color in zip(agents, colors):
            value = summary["targets"].get(agent)
            if value is None:
                continue
            ax1.axhline(value, linestyle="--", linewidth=0.9, color=color,
                        alpha=0.8, zorder=2)
            drawn = True
        if drawn:
            extra_h.append(Line2D([], [], linestyle="--", linewidth=0.9, color="0.3"))
            extra_l.append(r"target $\kappa_i V^{\mathrm{r}}$")
    t_min, t_max = min(t), max(t)
    ev_h, ev_l = _draw_events((ax1, ax2), summary["events"], t_min, t_max, Line2D)
    if t_max > t_min:
        ax1.set_xlim(t_min, t_max)
    ax1.set_ylabel(y_top)
    ax2.set_ylabel(y_bot)
    ax2.set_xlabel("Time (s)")
    for ax in (ax1, ax2):
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.tick_params(labelsize=9)
    ax1.set_title(_escape(summary["scenario"]), fontsize=10)
    handles, labels = _agent_handles(agents, lines, Line2D)
    ax1.legend(handles + extra_h + ev_h, labels + extra_l + ev_l,
               loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
               fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_atomic(fig, out_dir, name, fmt, mode):
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=out_dir)
    try:
        with os.fdopen(fd, "wb") as fh:
            fig.savefig(fh, format=fmt, dpi=150, metadata={"Date": None})
        os.chmod(tmp, mode)
        os.replace(tmp, os.path.join(out_dir, name))
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    configure_warnings(args.quiet)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.figure  # noqa: F401  (import errors surface here)
    except Exception as exc:  # ImportError or a broken installation
        fail(f"cannot import matplotlib: {exc}")

    try:
        series = read_timeseries(args.timeseries)
        summary = read_summary(args.summary)
    except InputError as exc:
        fail(exc)

    matplotlib.rcdefaults()  # ignore user matplotlibrc: reproducible output
    matplotlib.rcParams.update({
        "svg.hashsalt": SVG_HASHSALT,
        "svg.fonttype": "none",      # text stays text (searchable, small)
        "path.simplify": True,
        "axes.unicode_minus": True,
    })

    out_dir = args.out_dir
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        fail(InputError(exc.strerror or str(exc), out_dir))

    figures = (
        ("voltage_reactive",
         ("V", r"Output voltage $V_i$ (p.u.)"),
         ("Q", r"Reactive power $Q_i$ (p.u.)"), True),
        ("soc_power",
         ("E", r"State of charge $E_i$ (fraction)"),
         ("P", r"Active power $P_i$ (p.u.)"), False),
    )
    mode = 0o666 & ~_umask()
    for stem, top, bottom, targets in figures:
        fig = _figure(series, summary, matplotlib, top, bottom, targets)
        for fmt in ("png", "svg"):
            name = f"{stem}.{fmt}"
            try:
                save_atomic(fig, out_dir, name, fmt, mode)
            except OSError as exc:
                fail(InputError(exc.strerror or str(exc),
                                os.path.join(out_dir, name)))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.stderr.write(f"{PROG}: error: interrupted\n")
        sys.exit(130)
    except SystemExit:
        raise
    except Exception as exc:  # never a traceback
        fail(f"internal error: {type(exc).__name__}: {exc}")
