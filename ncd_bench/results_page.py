"""Results pages rendered from benchmark folders, so that published tables are generated, not typed.

A benchmark folder (``ncd-bench bench --out DIR``, :func:`ncd_bench.runner.run_benchmark`) holds
``report.json`` (the per-policy statistics), ``run.json`` (what the results depend on and what
each run or resume ran on: package versions, render backend, CPU, cores, git revision, the
command) and ``results.jsonl`` (one record per attempt). From those this module writes:

* a Markdown page (:func:`write_markdown`) with, per folder, where and how it was measured
  and the folder's tables as ``report.md`` has them (:func:`ncd_bench.runner.report_markdown`,
  the one table renderer). Written into a file that has the :data:`BEGIN_MARKER` /
  :data:`END_MARKER` pair, only the part between them is replaced, so hand-written text
  around the tables survives a regeneration (``docs/results.md``, ``make results``);
* a self-contained ``report.html`` per folder (:func:`write_html`): the same tables, the
  folder's PNG plots, one coloured cell per attempt in per-scene outcome strips, the attempts'
  videos (linked, with their first frame) and the failures grouped by reason. Everything but
  the videos is inside the file (no network: the page opens anywhere, offline).
"""

from __future__ import annotations

import base64
import html
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ncd_bench.exceptions import NcdBenchError
from ncd_bench.runner import RUN_MANIFEST, report_markdown

#: The file of a finished benchmark folder that the tables come from.
REPORT_JSON = "report.json"
#: The per-attempt records (outcome strips, videos, failures).
RESULTS_JSONL = "results.jsonl"
#: The page ``--html`` writes into each folder.
HTML_PAGE = "report.html"
#: The generated part of a Markdown page lies between these two lines.
BEGIN_MARKER = "<!-- ncd-bench report: generated part begins; edit the runs, not this part -->"
END_MARKER = "<!-- ncd-bench report: generated part ends -->"
#: Videos whose first frame is embedded; beyond these they are links only, so that a folder with
#: hundreds of videos still gives a page of a few megabytes, made in seconds.
MAX_FIRST_FRAMES = 100

#: Outcome -> (short label in a strip cell, cell colour). Unknown outcomes get grey and their name.
OUTCOME_STYLE = {
    "success": ("S", "#2e7d32"),
    "empty": ("E", "#9e9e9e"),
    "slipped": ("Sl", "#f9a825"),
    "dropped": ("D", "#ef6c00"),
    "unreachable": ("U", "#6a1b9a"),
    "collision": ("C", "#c62828"),
    "timeout": ("T", "#5d4037"),
    "sim_error": ("X", "#212121"),
    "no_grasp": ("N", "#1565c0"),
}
_UNKNOWN_STYLE = ("?", "#bdbdbd")


@dataclass(frozen=True)
class BenchFolder:
    """One benchmark folder's files, read."""

    path: Path
    report: dict[str, Any]
    #: ``run.json``; None for a folder written before runs recorded one.
    manifest: dict[str, Any] | None
    #: ``results.jsonl``'s records (empty when the file is gone).
    records: list[dict[str, Any]]


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise NcdBenchError(f"{path} is not JSON: {exc}") from None


def load_folder(path: Path) -> BenchFolder:
    """Read a benchmark folder.

    Raises:
        NcdBenchError: no such folder, no ``report.json`` in it (the run did not finish, or it
            is not a benchmark folder), or a file that is not what ``ncd-bench bench`` writes.
    """
    path = Path(path)
    if not path.is_dir():
        raise NcdBenchError(f"{path}: no such folder (a folder of `ncd-bench bench --out`)")
    report_path = path / REPORT_JSON
    if not report_path.is_file():
        raise NcdBenchError(
            f"{path} has no {REPORT_JSON}: not a finished benchmark folder "
            "(`ncd-bench bench ... --out DIR` writes it at the end of a run)"
        )
    report = _read_json(report_path)
    if not isinstance(report, dict) or not isinstance(report.get("policies"), dict):
        raise NcdBenchError(f"{report_path} has no 'policies' mapping (an ncd-bench report.json)")
    manifest_path = path / RUN_MANIFEST
    manifest = _read_json(manifest_path) if manifest_path.is_file() else None
    records = []
    results_path = path / RESULTS_JSONL
    if results_path.is_file():
        for line in results_path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut off by a crash, as the runner skips it
                continue
    return BenchFolder(path, report, manifest, records)


# --- provenance -------------------------------------------------------------------------------


def _when(started: str | None) -> str:
    """A session's start as ``2026-12-19 04:58 UTC``; unparsable text as it is."""
    if not started:
        return "unknown date"
    try:
        moment = datetime.fromisoformat(started)
    except ValueError:
        return started
    if moment.tzinfo is not None:
        return moment.astimezone(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return moment.strftime("%Y-%m-%d %H:%M")


def _revision(revision: str | None) -> str:
    if not revision:
        return "no git revision (not run from a checkout)"
    commit, dirty, _ = revision.partition("-dirty")
    return f"git {commit[:12]}" + (" (with uncommitted changes)" if dirty else "")


def _session_line(session: dict[str, Any]) -> str:
    workers = session.get("workers")
    parts = [
        _when(session.get("started")),
        _revision(session.get("git_revision")),
        f"ncd-bench {session.get('ncd-bench', '?')}",
        f"CPU {session.get('cpu', 'unknown')}",
        f"{session.get('cpu_count', '?')} cores",
        f"Ray {session['ray']}"
        if session.get("ray")
        else f"{workers} worker{'' if workers == 1 else 's'}",
    ]
    command = session.get("command")
    parts.append(f"command `{command}`" if command else "command not recorded")
    return ", ".join(parts)


def provenance_lines(folder: BenchFolder) -> list[str]:
    """Where and how the folder's results were measured, one fact per line (inline Markdown)."""
    report, manifest = folder.report, folder.manifest
    p = report.get("protocol", {})
    lines = [
        f"task `{report.get('task', '?')}`, {report.get('split', 'dev')} split, object set "
        f"{report.get('object_set', '?')}; {p.get('scenes', '?')} scenes x "
        f"{p.get('objects_per_scene', '?')} objects, up to {p.get('attempts_per_scene', '?')} "
        "attempts per scene",
        f"policies: {', '.join(report['policies']) or 'none'}",
    ]
    if manifest is None:
        written = datetime.fromtimestamp(
            (folder.path / REPORT_JSON).stat().st_mtime, timezone.utc
        ).strftime("%Y-%m-%d %H:%M UTC")
        lines.append(
            f"no {RUN_MANIFEST} (a folder of before runs recorded one): versions, CPU and "
            f"command not recorded; {REPORT_JSON} written {written} (file time)"
        )
        return lines
    env = manifest.get("environment")
    if env:
        lines.append(
            f"packages: mujoco {env.get('mujoco')}, torch {env.get('torch')}, numpy "
            f"{env.get('numpy')}; render backend {env.get('render_backend')}, plan threads "
            f"{env.get('plan_threads')}"
        )
    else:
        lines.append(f"packages and render backend: not recorded ({RUN_MANIFEST} format 1)")
    sessions = manifest.get("sessions") or []
    if not sessions:
        lines.append("date, revision, CPU and command: not recorded")
    for i, session in enumerate(sessions):
        label = "run" if i == 0 else "resumed"
        lines.append(f"{label}: {_session_line(session)}")
    return lines


# --- Markdown ---------------------------------------------------------------------------------


def _demoted(markdown: str, levels: int) -> str:
    """``markdown`` with every ATX heading ``levels`` deeper (a report's ``#`` under a page's)."""
    return re.sub(r"(?m)^(#{1,6}) ", lambda m: "#" * min(6, len(m[1]) + levels) + " ", markdown)


def folder_markdown(folder: BenchFolder, level: int = 2) -> str:
    """One folder's section: a heading of ``level`` naming it, its provenance, then
    ``report.md``'s tables, their headings below it."""
    lines = [f"{'#' * level} `{folder.path}`", ""]
    lines += [f"- {line}" for line in provenance_lines(folder)]
    lines += ["", _demoted(report_markdown(folder.report), level).rstrip("\n")]
    return "\n".join(lines)


def generated_markdown(
    folders: Sequence[BenchFolder], command: str | None = None, level: int = 2
) -> str:
    """The generated part of a page, markers included; each folder a section of ``level``."""
    how = f"`{command}`" if command else "`ncd-bench report`"
    parts = [
        BEGIN_MARKER,
        "",
        f"Generated by {how} from each folder's {REPORT_JSON} and {RUN_MANIFEST}; "
        "rerun it after the runs change instead of editing these tables.",
    ]
    parts += ["", *(folder_markdown(f, level) + "\n" for f in folders)]
    return "\n".join(parts).rstrip("\n") + "\n\n" + END_MARKER + "\n"


def write_markdown(
    folders: Sequence[BenchFolder],
    path: Path,
    command: str | None = None,
    title: str = "Benchmark results",
) -> Path:
    """Write the folders' tables to ``path``: between the markers if the file has them (each
    folder a section one level below the heading above the markers), else as a new page
    (``title`` its heading).

    Raises:
        NcdBenchError: ``path`` exists without the markers (it would be overwritten: a
            hand-written page marks where its tables go first), or with them out of order.
    """
    path = Path(path)
    if path.exists():
        text = path.read_text()
        begin, end = text.find(BEGIN_MARKER), text.find(END_MARKER)
        if begin < 0 and end < 0:
            raise NcdBenchError(
                f"{path} exists and has no generated part; put the two lines\n  {BEGIN_MARKER}\n"
                f"  {END_MARKER}\nwhere the tables go, or write to a new file"
            )
        if begin < 0 or end < begin:
            raise NcdBenchError(
                f"{path}: its generated-part markers are incomplete or out of order "
                f"({BEGIN_MARKER!r} must come before {END_MARKER!r})"
            )
        before, after = text[:begin], text[end + len(END_MARKER) :].removeprefix("\n")
        prose = re.sub(r"(?ms)^(```|~~~).*?^\1", "", before)  # a code block's "# ..." is no heading
        above = re.findall(r"(?m)^(#{1,6}) ", prose)
        level = min(6, len(above[-1]) + 1) if above else 2
        page = before + generated_markdown(folders, command, level) + after
    else:
        page = f"# {title}\n\n{generated_markdown(folders, command)}"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page)
    return path


# --- HTML -------------------------------------------------------------------------------------


def _inline_html(text: str) -> str:
    """Escaped text with Markdown's ``**bold**`` and `` `code` `` as HTML."""
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


def _table_cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip().strip("|").split("|")]


def markdown_to_html(markdown: str, heading_shift: int = 0) -> str:
    """HTML of the Markdown that :func:`~ncd_bench.runner.report_markdown` writes: headings,
    paragraphs, pipe tables and bullet lists (not a general Markdown converter)."""
    out: list[str] = []
    paragraph: list[str] = []
    lines = markdown.splitlines()

    def flush() -> None:
        if paragraph:
            out.append(f"<p>{_inline_html(' '.join(paragraph))}</p>")
            paragraph.clear()

    i = 0
    while i < len(lines):
        line = lines[i]
        heading = re.match(r"^(#{1,6}) (.*)$", line)
        if heading:
            flush()
            level = min(6, len(heading[1]) + heading_shift)
            out.append(f"<h{level}>{_inline_html(heading[2])}</h{level}>")
        elif line.startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            i -= 1
            header, body = rows[0], rows[1:]
            if body and re.fullmatch(r"\|[-:| ]+\|", body[0].strip()):
                body = body[1:]
            cells = "".join(f"<th>{_inline_html(c)}</th>" for c in _table_cells(header))
            table = [f"<table><thead><tr>{cells}</tr></thead><tbody>"]
            for row in body:
                cells = "".join(f"<td>{_inline_html(c)}</td>" for c in _table_cells(row))
                table.append(f"<tr>{cells}</tr>")
            out.append("\n".join([*table, "</tbody></table>"]))
        elif line.startswith("- "):
            flush()
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline_html(lines[i][2:])}</li>")
                i += 1
            i -= 1
            out.append("<ul>" + "".join(items) + "</ul>")
        elif not line.strip():
            flush()
        else:
            paragraph.append(line.strip())
        i += 1
    flush()
    return "\n".join(out)


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def first_frame_jpeg(video: Path) -> bytes | None:
    """The video's first frame as a JPEG, halved in size; None if imageio cannot read it."""
    try:
        import imageio.v3 as iio

        frame = iio.imread(video, index=0)
        return iio.imwrite("<bytes>", frame[::2, ::2, :3], extension=".jpg")
    except Exception:  # no ffmpeg plugin, a cut-off file: the link stays, the picture goes
        return None


def _style(outcome: str) -> tuple[str, str]:
    return OUTCOME_STYLE.get(outcome, _UNKNOWN_STYLE)


def _video_href(folder: BenchFolder, record: dict[str, Any]) -> str | None:
    """The record's video relative to the page, if the file is there."""
    name = record.get("video")
    if not name or not (folder.path / "videos" / name).is_file():
        return None
    return f"videos/{name}"


def _attempt_title(record: dict[str, Any]) -> str:
    text = f"scene {record.get('scene')}, attempt {record.get('attempt')}: {record.get('outcome')}"
    if record.get("outcome") != "success" and record.get("reason"):
        text += f" ({record['reason']})"
    if record.get("collided"):
        text += f"; {record.get('collisions', 0)} collision(s)"
    if record.get("target_name"):
        text += f"; target {record['target_name']}"
    return text


def _by_policy(folder: BenchFolder) -> dict[str, list[dict[str, Any]]]:
    """The records per policy, in the report's policy order, sorted by scene and attempt."""
    groups: dict[str, list[dict[str, Any]]] = {name: [] for name in folder.report["policies"]}
    for r in folder.records:
        groups.setdefault(r.get("policy", "?"), []).append(r)
    return {
        name: sorted(rs, key=lambda r: (r.get("scene", 0), r.get("attempt", 0)))
        for name, rs in groups.items()
        if rs
    }


def outcome_strips_html(folder: BenchFolder) -> str:
    """Per policy, one row per scene and one coloured cell per attempt (its outcome)."""
    if not folder.records:
        return f"<p>No {RESULTS_JSONL} records in this folder.</p>"
    legend = "".join(
        f'<span class="legend" style="background:{colour}">{label}</span> {html.escape(name)} '
        for name, (label, colour) in OUTCOME_STYLE.items()
    )
    out = [
        f"<p>{legend}</p>",
        "<p>One cell per attempt, in order; a red outline: the attempt had a collision "
        "(<code>collided</code>); a cell with a video links to it. Hover for the reason.</p>",
    ]
    for policy, records in _by_policy(folder).items():
        rows: dict[int, list[dict[str, Any]]] = {}
        for r in records:
            rows.setdefault(r.get("scene", 0), []).append(r)
        out.append(f"<h3>{html.escape(policy)}</h3>")
        out.append('<table class="strips"><tbody>')
        for scene, attempts in rows.items():
            seed = attempts[0].get("seed")
            cells = []
            for r in attempts:
                label, colour = _style(r.get("outcome", "?"))
                classes = "attempt collided" if r.get("collided") else "attempt"
                href = _video_href(folder, r)
                text = f'<a href="{html.escape(href)}">{label}</a>' if href else label
                cells.append(
                    f'<td class="{classes}" style="background:{colour}" '
                    f'title="{html.escape(_attempt_title(r))}">{text}</td>'
                )
            seed_text = f" (seed {seed})" if seed is not None else ""
            out.append(f"<tr><th>scene {scene}{seed_text}</th>{''.join(cells)}</tr>")
        out.append("</tbody></table>")
    return "\n".join(out)


def failures_html(folder: BenchFolder) -> str:
    """The failed attempts grouped by outcome, most frequent first."""
    failed = [r for r in folder.records if r.get("outcome") != "success"]
    if not failed:
        return "<p>No failed attempts.</p>"
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in failed:
        groups.setdefault(r.get("outcome", "?"), []).append(r)
    out = []
    for outcome, records in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0])):
        reason = records[0].get("reason") or ""
        per_policy: dict[str, int] = {}
        for r in records:
            per_policy[r.get("policy", "?")] = per_policy.get(r.get("policy", "?"), 0) + 1
        counts = ", ".join(f"{html.escape(p)} {n}" for p, n in per_policy.items())
        out.append(
            f'<h3 id="failure-{html.escape(outcome)}"><code>{html.escape(outcome)}</code>: '
            f"{html.escape(reason)} ({len(records)}: {counts})</h3>"
        )
        out.append(
            "<table><thead><tr><th>policy</th><th>scene</th><th>attempt</th><th>target</th>"
            "<th>collisions</th><th>message</th><th>video</th></tr></thead><tbody>"
        )
        for r in sorted(records, key=lambda r: (r.get("policy", ""), r.get("scene", 0))):
            href = _video_href(folder, r)
            video = f'<a href="{html.escape(href)}">{html.escape(r["video"])}</a>' if href else ""
            out.append(
                f"<tr><td>{html.escape(str(r.get('policy')))}</td><td>{r.get('scene')}</td>"
                f"<td>{r.get('attempt')}</td><td>{html.escape(str(r.get('target_name') or ''))}</td>"
                f"<td>{r.get('collisions', 0)}</td><td>{html.escape(r.get('message') or '')}</td>"
                f"<td>{video}</td></tr>"
            )
        out.append("</tbody></table>")
    return "\n".join(out)


def videos_html(folder: BenchFolder) -> str:
    """The recorded attempts' videos: a link each, with its first frame while there are few."""
    recorded = [(r, _video_href(folder, r)) for r in folder.records]
    recorded = [(r, href) for r, href in recorded if href]
    if not recorded:
        return "<p>No videos recorded (<code>ncd-bench bench --video N</code> records them).</p>"
    out = ['<div class="videos">']
    for n, (r, href) in enumerate(recorded):
        frame = first_frame_jpeg(folder.path / href) if n < MAX_FIRST_FRAMES else None
        picture = (
            f'<img src="{_data_uri(frame, "image/jpeg")}" alt="first frame of {html.escape(href)}">'
            if frame
            else html.escape(Path(href).name)
        )
        caption = f"{r.get('policy')}, {_attempt_title(r)}"
        out.append(
            f'<figure class="video"><a href="{html.escape(href)}">{picture}</a>'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    out.append("</div>")
    if len(recorded) > MAX_FIRST_FRAMES:
        out.append(
            f"<p>First frames of the first {MAX_FIRST_FRAMES} videos; the rest are links.</p>"
        )
    return "\n".join(out)


def plots_html(folder: BenchFolder) -> str:
    """The folder's PNG plots (``rates.png``, ``scenes.png``, ...), embedded."""
    plots = sorted(folder.path.glob("*.png"))
    if not plots:
        return "<p>No plots in this folder.</p>"
    return "\n".join(
        f'<figure><img src="{_data_uri(p.read_bytes(), "image/png")}" alt="{html.escape(p.name)}">'
        f"<figcaption>{html.escape(p.name)}</figcaption></figure>"
        for p in plots
    )


_CSS = """
body { font-family: sans-serif; margin: 2em; max-width: 110em; color: #212121; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; font-size: 0.9em; }
table.strips td.attempt { color: #fff; text-align: center; min-width: 2em; font-weight: bold; }
table.strips td.attempt a { color: #fff; }
table.strips td.collided { outline: 3px solid #d50000; outline-offset: -3px; }
span.legend { color: #fff; padding: 0 0.4em; font-weight: bold; }
figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figure img { max-width: 100%; }
div.videos figure { width: 250px; font-size: 0.8em; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def folder_html(folder: BenchFolder) -> str:
    """The whole ``report.html`` of one folder."""
    title = f"{folder.report.get('task', '?')} results: {folder.path}"
    provenance = "".join(f"<li>{_inline_html(line)}</li>" for line in provenance_lines(folder))
    sections = [
        ("provenance", "Where and how it ran", f"<ul>{provenance}</ul>"),
        ("tables", "Tables", markdown_to_html(report_markdown(folder.report), heading_shift=2)),
        ("plots", "Plots", plots_html(folder)),
        ("outcomes", "Outcomes per scene", outcome_strips_html(folder)),
        ("failures", "Failures by reason", failures_html(folder)),
        ("videos", "Videos", videos_html(folder)),
    ]
    body = "\n".join(
        f'<section id="{key}"><h2>{heading}</h2>\n{content}\n</section>'
        for key, heading, content in sections
    )
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n<p>Generated by <code>ncd-bench report</code> from "
        f"<code>{html.escape(str(folder.path))}</code>.</p>\n{body}\n</body>\n</html>\n"
    )


def write_html(folder: BenchFolder) -> Path:
    """Write ``report.html`` into the folder; its path."""
    path = folder.path / HTML_PAGE
    path.write_text(folder_html(folder))
    return path
