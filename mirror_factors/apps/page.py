"""One self-contained HTML page of figures, tables and copyable text (the one template).

A :class:`Page` collects HTML blocks, plotly figure dicts (from
:mod:`mirror_factors.apps.figures`) and *views* (one plot area that a click on a table row
fills with that row's figure); :meth:`Page.render` writes them into :data:`TEMPLATE` with
plotly's JavaScript bundle inlined, so that the file opens with no network. The script in
the template is generic (draw every ``data-figure`` div, sort tables, show a row's figure,
copy a block's text). A live page (:meth:`Page.render` with ``live``) adds
:data:`LIVE_SCRIPT`: it polls a JSON state and redraws, in place (``Plotly.react``), each
figure whose revision changed, from figure dicts the server built with the same functions,
and sets the text of the elements the state names.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from typing import Any

from mirror_factors.io.output import finite_json

Figure = dict[str, Any]

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
       color: #222; background: #fafafa; }
main { max-width: 1280px; margin: 0 auto; padding: 12px 24px 48px; }
h1 { font-size: 1.5em; margin: 12px 0 4px; }
h2 { font-size: 1.2em; margin: 28px 0 8px; border-bottom: 1px solid #ddd; padding-bottom: 4px; }
h3 { font-size: 1.05em; margin: 18px 0 6px; }
section.camera { border-left: 4px solid #9ab; padding-left: 14px; margin-top: 24px; }
.meta { color: #666; font-size: 0.9em; }
.verdict { display: inline-block; padding: 4px 14px; border-radius: 4px; font-weight: 700;
           letter-spacing: 0.04em; color: white; }
.verdict.good { background: #2e7d32; } .verdict.suspect { background: #d84315; }
.verdict.other { background: #607d8b; }
table { border-collapse: collapse; font-size: 0.9em; background: white; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #eef1f4; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th:after { content: " \\2195"; color: #999; }
table.rows tbody tr { cursor: pointer; } table.rows tbody tr:hover { background: #eef6ff; }
tr.selected { background: #d7e9ff !important; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
.advice td:first-child { width: 55%; }
.code { position: relative; margin: 6px 0; }
.code .label { font-size: 0.85em; color: #555; }
.code pre { background: #f0f2f4; border: 1px solid #ddd; padding: 8px 70px 8px 8px;
            margin: 2px 0; overflow-x: auto; font-size: 0.85em; white-space: pre; }
.code button { position: absolute; right: 6px; bottom: 8px; font-size: 0.8em; }
.plot { background: white; border: 1px solid #e3e3e3; margin: 8px 0; min-height: 120px; }
.row { display: flex; gap: 16px; align-items: flex-start; flex-wrap: wrap; }
.row > * { flex: 1 1 420px; min-width: 0; }
.row > .scroll { flex: 0 1 auto; }
.scroll { max-height: 560px; overflow-y: auto; border: 1px solid #e3e3e3; }
.note { color: #555; font-size: 0.9em; }
ul.note:empty::before, ol.items:empty::before { content: "none yet"; font-style: italic; }
ul.weak li { margin-bottom: 4px; }
.instruction { font-size: 1.25em; font-weight: 700; margin: 8px 0; min-height: 1.3em; }
ol.items { max-height: 220px; overflow-y: auto; font-size: 0.9em; margin: 0;
           background: white; border: 1px solid #e3e3e3; padding: 6px 6px 6px 36px; }
"""

SCRIPT = """
const DATA = JSON.parse(document.getElementById("page-data").textContent);
const CONFIG = {responsive: true, displaylogo: false};
function draw(div, fig) { return Plotly.react(div, fig.data, fig.layout, CONFIG); }
// one figure per task, so that the text shows at once and the page stays responsive
function drawEach(jobs) {
  if (jobs.length) { jobs.shift()(); setTimeout(() => drawEach(jobs), 0); }
}
const JOBS = Array.from(document.querySelectorAll("[data-figure]")).map(
  div => () => draw(div, DATA.figures[div.dataset.figure]));
function cellValue(tr, col) {
  const td = tr.children[col];
  const v = td.dataset.sort;
  return v === undefined ? td.textContent.trim() : parseFloat(v);
}
function sortTable(table, col, th) {
  const body = table.tBodies[0];
  const rows = Array.from(body.rows);
  const asc = th.dataset.dir !== "asc";
  table.querySelectorAll("th").forEach(h => delete h.dataset.dir);
  th.dataset.dir = asc ? "asc" : "desc";
  rows.sort((a, b) => {
    const x = cellValue(a, col), y = cellValue(b, col);
    const bad = v => (typeof v === "number" && isNaN(v));
    if (bad(x) || bad(y)) { return bad(x) - bad(y); }
    return (x < y ? -1 : x > y ? 1 : 0) * (asc ? 1 : -1);
  });
  rows.forEach(r => body.appendChild(r));
}
function showItem(name, index) {
  const view = DATA.views[name];
  const div = document.getElementById(view.target);
  document.querySelectorAll(`table[data-view="${name}"] tr.selected`).forEach(
    r => r.classList.remove("selected"));
  const tr = document.querySelector(`table[data-view="${name}"] tr[data-item="${index}"]`);
  if (tr) { tr.classList.add("selected"); }
  const item = view.items[index];
  const layout = Object.assign({}, view.base, item.layout || {});
  div.dataset.shown = String(index);
  return draw(div, {data: item.data, layout: layout});
}
document.querySelectorAll("table.sortable").forEach(table => {
  table.querySelectorAll("th").forEach(
    (th, col) => th.addEventListener("click", () => sortTable(table, col, th)));
});
document.querySelectorAll("table[data-view]").forEach(table => {
  const name = table.dataset.view;
  table.querySelectorAll("tbody tr[data-item]").forEach(
    tr => tr.addEventListener("click", () => showItem(name, +tr.dataset.item)));
  if (DATA.views[name].first !== null) {
    JOBS.push(() => { if (!document.getElementById(DATA.views[name].target).dataset.shown) {
      showItem(name, DATA.views[name].first); } });
  }
});
drawEach(JOBS);
function copyText(button) {
  const text = button.parentElement.querySelector("pre").textContent;
  const done = () => { button.textContent = "copied"; setTimeout(
    () => { button.textContent = "copy"; }, 1200); };
  const fallback = () => {
    const area = document.createElement("textarea");
    area.value = text; document.body.appendChild(area); area.select();
    document.execCommand("copy"); area.remove(); done();
  };
  if (navigator.clipboard && window.isSecureContext) {
    navigator.clipboard.writeText(text).then(done, fallback);
  } else { fallback(); }
}
document.querySelectorAll(".code button").forEach(
  b => b.addEventListener("click", () => copyText(b)));
"""

LIVE_SCRIPT = """
// a live page: DATA.live = {url, period, status, ended, lists}; the state at url has
// figures {key: figure} with revisions {key: r} (a figure is redrawn when r changes; the
// first state redraws all), text {element id: text} and lists {element id: [item text]}.
// A figure's layout images that are not data: URIs are fetched first and drawn from a blob:
// URL (the frame shown stays until the next one is in: no flicker)
const LIVE = DATA.live;
const DRAWN = {}, BLOBS = {};
function liveText(id, text) {
  const el = document.getElementById(id);
  if (el && el.textContent !== text) { el.textContent = text; }
}
function liveList(id, items) {
  const el = document.getElementById(id);
  if (!el || el.dataset.items === JSON.stringify(items)) { return; }
  el.dataset.items = JSON.stringify(items);
  el.replaceChildren(...items.map(t => {
    const li = document.createElement("li"); li.textContent = t; return li; }));
}
async function liveImages(key, fig) {
  const urls = [];
  for (const image of (fig.layout && fig.layout.images) || []) {
    if (image.source && !image.source.startsWith("data:")) {
      const reply = await fetch(image.source, {cache: "no-store"});
      if (!reply.ok) { throw new Error(`${image.source}: ${reply.status}`); }
      image.source = URL.createObjectURL(await reply.blob());
      urls.push(image.source);
    }
  }
  const old = BLOBS[key] || [];
  BLOBS[key] = urls;
  return () => old.forEach(u => URL.revokeObjectURL(u));
}
async function liveUpdate(state) {
  Object.entries(state.text || {}).forEach(([id, text]) => liveText(id, text));
  Object.entries(state.lists || {}).forEach(([id, items]) => liveList(id, items));
  for (const [key, fig] of Object.entries(state.figures || {})) {
    const rev = String(state.revisions[key]);
    const div = document.querySelector(`[data-figure="${key}"]`);
    if (div && DRAWN[key] !== rev) {
      const release = await liveImages(key, fig);
      await draw(div, fig);
      release();
      DRAWN[key] = div.dataset.revision = rev;
    }
  }
}
async function livePoll() {
  try {
    const reply = await fetch(LIVE.url, {cache: "no-store"});
    if (!reply.ok) { throw new Error(reply.statusText); }
    await liveUpdate(await reply.json());
  } catch (e) {
    liveText(LIVE.status, LIVE.ended);
    return;
  }
  setTimeout(livePoll, LIVE.period);
}
Object.entries(LIVE.lists || {}).forEach(([id, items]) => liveList(id, items));
livePoll();
"""

TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>{style}</style>
</head>
<body>
<main>
{body}
</main>
<script>{plotly}</script>
<script type="application/json" id="page-data">{data}</script>
<script>{script}</script>
</body>
</html>
"""


def esc(text: Any) -> str:
    """Any value as HTML text (escaped)."""
    return html.escape(str(text), quote=True)


def script_json(value: Any) -> str:
    """``value`` as JSON that is safe inside a ``<script>`` element."""
    try:
        text = json.dumps(value, allow_nan=False, separators=(",", ":"))
    except ValueError:
        text = json.dumps(finite_json(value), allow_nan=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def plotly_bundle() -> str:
    """plotly.js, minified, from the plotly package (its offline bundle)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


Cell = Any | tuple[str, float]  # shown as is, or (text, sort key) for a sortable number


class Page:
    """Blocks of a page, in order, with the figures and views they show."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.parts: list[str] = []
        self.figures: dict[str, Figure] = {}
        self.views: dict[str, dict[str, Any]] = {}

    def add(self, raw_html: str) -> None:
        """Append HTML (already escaped)."""
        self.parts.append(raw_html)

    def heading(self, level: int, text: str, anchor: str | None = None) -> None:
        ident = f' id="{esc(anchor)}"' if anchor else ""
        self.add(f"<h{level}{ident}>{esc(text)}</h{level}>")

    def paragraph(self, text: str, css: str = "") -> None:
        self.add(f'<p class="{css}">{esc(text)}</p>' if css else f"<p>{esc(text)}</p>")

    def bullets(self, items: Sequence[str], css: str = "") -> None:
        if items:
            cls = f' class="{css}"' if css else ""
            self.add(f"<ul{cls}>" + "".join(f"<li>{esc(i)}</li>" for i in items) + "</ul>")

    def figure(self, key: str, fig: Figure, wrap: bool = True) -> str:
        """A plot of ``fig``; returns its div (appended to the page when ``wrap``)."""
        self.figures[key] = fig
        div = f'<div class="plot" id="fig-{esc(key)}" data-figure="{esc(key)}"></div>'
        if wrap:
            self.add(div)
        return div

    def code(self, label: str, text: str) -> None:
        """A block of text to copy, with its label and a copy button."""
        self.add(f'<div class="code"><div class="label">{esc(label)}</div>'
                 f"<pre>{esc(text)}</pre><button type=\"button\">copy</button></div>")

    def table(self, headers: Sequence[str], rows: Sequence[Sequence[Cell]],
              sortable: bool = False, view: str | None = None, css: str = "",
              wrap: bool = True) -> str:
        """A table; a ``(text, number)`` cell sorts by the number. With ``view``, a click on
        row ``i`` shows that view's item ``i``."""
        classes = " ".join(c for c in (css, "sortable" if sortable else "",
                                       "rows" if view else "") if c)
        head = "".join(f"<th>{esc(h)}</th>" for h in headers)
        body = []
        for i, row in enumerate(rows):
            cells = []
            for cell in row:
                if isinstance(cell, tuple):
                    text, key = cell[0], float(cell[1])
                    cells.append(f'<td class="num" data-sort="{key!r}">{esc(text)}</td>')
                else:
                    cells.append(f"<td>{esc(cell)}</td>")
            item = f' data-item="{i}"' if view else ""
            body.append(f"<tr{item}>" + "".join(cells) + "</tr>")
        attrs = (f' class="{classes}"' if classes else "") + (
            f' data-view="{esc(view)}"' if view else "")
        out = (f"<table{attrs}><thead><tr>{head}</tr></thead><tbody>" + "".join(body)
               + "</tbody></table>")
        if wrap:
            self.add(out)
        return out

    def view(self, key: str, base_layout: dict[str, Any], items: Sequence[Figure],
             first: int | None = 0) -> str:
        """A plot area that shows ``items[i]`` (its data, its layout over ``base_layout``)
        when row ``i`` of the table with ``view=key`` is clicked, ``items[first]`` at load;
        returns its div (not appended)."""
        target = f"view-{key}"
        self.views[key] = {"target": target, "base": base_layout, "items": list(items),
                           "first": first if items else None}
        return f'<div class="plot" id="{esc(target)}"></div>'

    def render(self, live: dict[str, Any] | None = None) -> str:
        """The page's HTML. ``live``: poll a state (``url``, every ``period`` ms; on failure
        the element ``status`` says ``ended``; ``lists`` to fill at load) with
        :data:`LIVE_SCRIPT`."""
        data: dict[str, Any] = {"figures": self.figures, "views": self.views}
        script = SCRIPT
        if live is not None:
            data["live"] = live
            script += LIVE_SCRIPT
        return TEMPLATE.format(title=esc(self.title), style=STYLE, plotly=plotly_bundle(),
                               body="\n".join(self.parts), data=script_json(data),
                               script=script)
