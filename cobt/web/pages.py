"""The live view's HTML: one function per page, from the services' JSON answers to a page.

Everything a page shows that came from a peer (skill and robot names, sources, reasons, error
messages) is untrusted and goes through :func:`esc`; nothing is put into a page unescaped except
this module's own markup. The pages are plain HTML with one stylesheet and one script
(``static/``); no build step.
"""

from __future__ import annotations

import html
import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any
from urllib.parse import quote

VARIABLES = ("g", "o", "e")


def esc(value: Any) -> str:
    """``value`` as text safe inside HTML elements and quoted attributes."""
    return html.escape("" if value is None else str(value), quote=True)


def url(*parts: str) -> str:
    """A path of URL-quoted ``parts`` (names are checked before, this is belt and braces)."""
    return "/" + "/".join(quote(p, safe="") for p in parts)


def page(title: str, body: str, script: bool = False) -> str:
    """A whole page: head, the navigation bar and ``body`` (already escaped markup)."""
    js = '<script src="/static/live.js" defer></script>' if script else ""
    return (
        "<!doctype html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)} · CoBT</title>"
        f'<link rel="stylesheet" href="/static/style.css">{js}</head>\n'
        '<body><nav><a href="/">CoBT live view</a> · <a href="/">skills</a> · '
        '<a href="/robots">robots</a></nav>\n'
        f"<main>\n<h1>{esc(title)}</h1>\n{body}\n</main></body></html>\n"
    )


def error_page(title: str, code: str, message: str) -> str:
    return page(title, f'<p class="error">[{esc(code)}] {esc(message)}</p>')


def _cell(conditions: Mapping[str, Any]) -> str:
    return esc(", ".join(f"{v}={conditions[v]}" for v in VARIABLES if v in conditions) or "—")


def _table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "") -> str:
    """A table; ``rows`` hold markup (escape the cells before)."""
    th = "".join(f"<th>{esc(h)}</th>" for h in head)
    trs = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>'


def robots_table(robots: Sequence[Mapping[str, Any]]) -> str:
    """The robots that are up: id (a link to its run page), task, state, what it runs."""
    if not robots:
        return '<p class="empty">no robots are up (start one: <code>cobt serve robot …</code>)</p>'
    rows = []
    for r in robots:
        state = r.get("state") or "?"
        doing = f"{esc(r.get('skill'))} (run {esc(r.get('run'))})" if r.get("skill") else "—"
        if r.get("error"):
            doing = f'<span class="error">{esc(r["error"])}</span>'
        rows.append(
            (
                f'<a href="{url("robots", r["robot"])}">{esc(r["robot"])}</a>',
                esc(r.get("task") or "?"),
                f'<span class="state state-{esc(state)}">{esc(state)}</span>',
                doing,
            )
        )
    return _table(("robot", "task", "state", "skill"), rows, "robots")


def index(listing: Mapping[str, Any], robots: Sequence[Mapping[str, Any]]) -> str:
    """The knowledge base (skills, composites, unreadable records) and the robots."""
    skills = listing.get("skills", [])
    rows = [
        (
            f'<a class="skill" href="{url("skills", s["skill"])}">{esc(s["skill"])}</a>',
            f"{esc(s['target'])} → {esc(s['goal'])}",
            esc(s["actions"]),
            esc(s["conflicts"]) if s["conflicts"] else "—",
            esc(s.get("source")),
            esc(s.get("created")),
        )
        for s in skills
    ]
    body = ["<h2>Skills</h2>"]
    body.append(
        _table(("skill", "target → goal", "actions", "conflicts", "source", "created"), rows)
        if rows
        else '<p class="empty">no skills yet (teach one: <code>cobt call learn DEMO.csv '
        "--name NAME</code>)</p>"
    )
    composites = listing.get("composites", [])
    body.append("<h2>Composites</h2>")
    body.append(
        "<ul>"
        + "".join(
            f'<li><a class="composite" href="{url("skills", c)}">{esc(c)}</a></li>'
            for c in composites
        )
        + "</ul>"
        if composites
        else '<p class="empty">no composites (<code>cobt call compose SCENE.json</code>)</p>'
    )
    for u in listing.get("unreadable", []):
        body.append(f'<p class="error">{esc(u["skill"])}: unreadable: {esc(u["error"])}</p>')
    body += ["<h2>Robots</h2>", robots_table(robots)]
    return page("Knowledge base", "\n".join(body))


def _explanations(explained: Mapping[str, Any]) -> str:
    parts = []
    for a in explained.get("actions", []):
        items = []
        for c in a.get("conditions", []):
            reasons = "".join(
                f'<li>{esc(r["text"])} <code class="atom">{esc(r["atom"])}</code></li>'
                for r in c.get("reasons", [])
            )
            items.append(
                f'<li><span class="cond {esc(c["role"])}">{esc(c["role"])} '
                f"{esc(c['variable'])}={esc(c['value'])}</span> "
                f'<code class="atom">{esc(c["atom"])}</code><ul>{reasons}</ul></li>'
            )
        for c in a.get("conflicts", []):
            items.append(f'<li class="error">conflict [{esc(c["kind"])}] {esc(c["message"])}</li>')
        parts.append(
            f'<section class="explained" id="why-{esc(a["index"])}"><h3>action {esc(a["index"])} '
            f"{esc(a['label'])} <small>t = {float(a['t_start']):.2f}–{float(a['t_end']):.2f} s"
            f"</small></h3><ul>{''.join(items)}</ul></section>"
        )
    for r in explained.get("repairs", []):
        parts.append(f'<p class="repair">repair applied: {esc(json.dumps(r))}</p>')
    return "\n".join(parts)


def _figure(name: str, kind: str, caption: str) -> str:
    src = url("skills", name, "figure", f"{kind}.svg")
    return (
        f'<figure class="figure" id="figure-{kind}"><a href="{src}"><img src="{src}" '
        f'alt="{esc(caption)} of {esc(name)}" data-figure="{kind}"></a>'
        f'<figcaption>{esc(caption)} · <a href="{url("skills", name, "figure", kind + ".png")}">'
        "PNG</a></figcaption></figure>"
    )


def _run_form(name: str, robots: Sequence[str]) -> str:
    if not robots:
        return '<p class="empty">no robots are up to run it on</p>'
    links = " ".join(
        f'<a class="run" href="{url("robots", r)}?skill={quote(name, safe="")}">{esc(r)}</a>'
        for r in robots
    )
    return f"<p>run it on: {links}</p>"


def skill(
    shown: Mapping[str, Any], explained: Mapping[str, Any] | None, robots: Sequence[str]
) -> str:
    """A skill: its table, conflicts, explanations, figures, XML and where to run it."""
    name = shown["skill"]
    rows = [
        (
            f"{esc(a['index'])} {esc(a['label'])}",
            _cell(a["pre"]),
            _cell(a["eff"]),
            esc(a["relative_object"]),
            f"{float(a['t_start']):.2f}–{float(a['t_end']):.2f}",
        )
        for a in shown["actions"]
    ]
    states = " ".join(
        "(" + ",".join(esc(s.get(v) or "_") for v in VARIABLES) + ")" for s in shown["states"]
    )
    body = [
        f'<p class="meta">target <b>{esc(shown["target"])}</b>, goal <b>{esc(shown["goal"])}</b>; '
        f"{len(shown['actions'])} actions from {esc(shown['n_samples'])} samples of "
        f"<code>{esc(shown.get('source'))}</code>; created {esc(shown.get('created'))}</p>",
        f'<p class="meta">states at the boundaries (g,o,e): <code>{states}</code></p>',
        _table(("action", "pre", "eff", "relative object", "t (s)"), rows, "conditions"),
    ]
    body += [
        f'<p class="error">conflict [{esc(c["kind"])}] {esc(c["message"])}</p>'
        for c in shown.get("conflicts", [])
    ]
    body.append(
        f'<p><a class="download" href="{url("skills", name + ".xml")}" download>'
        "BehaviorTree.CPP v4 XML</a> (Groot2 opens it)</p>"
    )
    body.append(_run_form(name, robots))
    body += [
        "<h2>Figures</h2>",
        _figure(name, "segmentation", "segmentation: speed, change points, boundaries, states"),
        _figure(name, "tree", "behaviour tree"),
        "<h2>Why each condition is there</h2>",
    ]
    body.append(
        _explanations(explained)
        if explained is not None
        else '<p class="empty">no explanation available</p>'
    )
    body.append(f'<h2>Tree</h2><pre class="tree">{esc(shown.get("tree"))}</pre>')
    return page(f"skill {name}", "\n".join(body), script=True)


def composite(name: str, components: Sequence[Mapping[str, Any]], robots: Sequence[str]) -> str:
    """A composite: its goal-adapted component skills in order, its tree picture and XML."""
    rows = [
        (
            esc(i),
            f'<a href="{url("skills", str(c.get("skill")))}">{esc(c.get("skill"))}</a>',
            f"{esc(c.get('target'))} → {esc(c.get('goal'))}",
            esc(len(c.get("actions", []))),
        )
        for i, c in enumerate(components, start=1)
    ]
    body = [
        _table(("#", "component skill", "target → goal", "actions"), rows, "components"),
        f'<p><a class="download" href="{url("skills", name + ".xml")}" download>'
        "BehaviorTree.CPP v4 XML</a></p>",
        _run_form(name, robots),
        "<h2>Tree</h2>",
        _figure(name, "tree", "behaviour tree"),
    ]
    return page(f"composite {name}", "\n".join(body), script=True)


def robots(rows: Sequence[Mapping[str, Any]]) -> str:
    return page("Robots", robots_table(rows))


def run(robot: Mapping[str, Any], names: Sequence[str], chosen: str | None) -> str:
    """A robot's run page: start or stop an execution, watch its tree live."""
    rid = str(robot["robot"])
    options = "".join(
        f'<option value="{esc(n)}"{" selected" if n == chosen else ""}>{esc(n)}</option>'
        for n in names
    )
    body = f"""
<p class="meta">task <b>{esc(robot.get("task") or "?")}</b> · state
<span id="state" class="state">{esc(robot.get("state") or "?")}</span>
· connection <span id="connection">connecting…</span></p>
<form id="run-form" class="run-form" autocomplete="off">
  <label>skill <select id="skill" name="skill">{options}</select></label>
  <label>placement seed <input id="seed" name="seed" type="number" min="0" value="0"></label>
  <button id="start" type="submit">Start</button>
  <button id="stop" type="button">Stop</button>
</form>
<p id="run-error" class="error" hidden></p>
<section id="live" data-robot="{esc(rid)}">
  <p>run <span id="run">—</span> · skill <span id="run-skill">—</span> · tick <span id="ticks">0</span>
  · t = <span id="sim-time">0.00</span> s · current action <b id="current">—</b></p>
  <p id="outcome" class="outcome" hidden></p>
  <div class="live-grid">
    <div><h2>Tree</h2><ul id="tree" class="live-tree"><li class="empty">no tree yet</li></ul></div>
    <div><h2>Status changes <small>(<span id="change-count">0</span>)</small></h2>
      <ol id="changes" class="changes"></ol></div>
  </div>
</section>
"""
    return page(f"robot {rid}", body, script=True)
