"""HTML of the report and the index: `string.Template` pages, inline CSS, no network, relative links.

Everything the pages show is escaped here (`html.escape`); links point only at the run's own
files (``report/*.png``, ``video.mp4``) or, from the index, at ``<run>/report.html``.
"""

from html import escape
from string import Template

STYLE = """
:root { --ink:#1d2330; --muted:#5c6577; --line:#e3e6ec; --bg:#f6f7f9; --card:#fff; --bad:#fde2e1;
        --badink:#a11a14; --ok:#1f7a3a; --accent:#2f5fb3; }
* { box-sizing: border-box; }
body { margin:0; font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif;
       color:var(--ink); background:var(--bg); }
header.top { background:#1d2330; color:#fff; padding:18px 28px 16px; }
header.top h1 { margin:0 0 4px; font-size:21px; font-weight:600; }
header.top .sub { color:#c5cbd8; font-size:13px; }
header.top a { color:#9fc0ff; }
main { max-width:1160px; margin:0 auto; padding:18px 22px 40px; }
section { background:var(--card); border:1px solid var(--line); border-radius:8px; padding:14px 18px;
          margin:0 0 16px; }
h2 { font-size:16px; margin:0 0 10px; }
p.note { color:var(--muted); margin:4px 0 10px; }
.badge { display:inline-block; padding:1px 9px; border-radius:10px; font-weight:600; font-size:12px; }
.badge.ok { background:#e2f5e8; color:var(--ok); } .badge.bad { background:var(--bad); color:var(--badink); }
dl.meta { display:grid; grid-template-columns:190px 1fr; gap:3px 14px; margin:0; }
dl.meta dt { color:var(--muted); } dl.meta dd { margin:0; overflow-wrap:anywhere; }
code { font:12px/1.4 ui-monospace,"DejaVu Sans Mono",monospace; background:#f0f2f5; padding:1px 4px;
       border-radius:3px; }
.videorow { display:flex; flex-direction:column; gap:10px; }
video { width:100%; max-width:1120px; aspect-ratio:16/9; background:#000; border-radius:6px; }
ol.chapters { list-style:none; margin:0; padding:0; display:grid; gap:4px;
              grid-template-columns:repeat(auto-fill, minmax(250px, 1fr)); max-height:300px; overflow:auto; }
ol.chapters li { margin:0; }
ol.chapters button { width:100%; text-align:left; border:1px solid var(--line); background:#fafbfc;
                     border-radius:5px; padding:5px 9px; cursor:pointer; font:inherit; color:inherit; }
ol.chapters button:hover { background:#eef3fc; border-color:#c6d5f0; }
ol.chapters .t { font-variant-numeric:tabular-nums; color:var(--accent); font-weight:600; margin-right:8px; }
ol.chapters .sw { display:inline-block; width:10px; height:10px; border-radius:50%; margin-right:6px; }
figure { margin:0; } figure img { max-width:100%; height:auto; display:block; margin:0 auto; }
.figrow { display:flex; flex-wrap:wrap; gap:12px; justify-content:center; }
table { border-collapse:collapse; width:100%; font-variant-numeric:tabular-nums; font-size:13px; }
th, td { padding:4px 8px; border-bottom:1px solid var(--line); text-align:right; white-space:nowrap; }
th { background:#f3f5f8; position:sticky; top:0; font-weight:600; white-space:normal; vertical-align:bottom; }
td.l, th.l { text-align:left; }
td.bad { background:var(--bad); color:var(--badink); font-weight:600; }
.tablewrap { max-height:520px; overflow:auto; border:1px solid var(--line); border-radius:6px; }
ul.findings { margin:6px 0 0 18px; padding:0; }
.muted { color:var(--muted); font-size:12px; }
header.top code { background:#2c3446; color:#e6e9f0; }
img.thumb { width:220px; height:auto; border:1px solid var(--line); border-radius:4px; display:block; }
h3 { font-size:14px; margin:12px 0 6px; }
ul.files { margin:0 0 6px 18px; padding:0; }
pre.cert { font:12px/1.45 ui-monospace,"DejaVu Sans Mono",monospace; background:#f6f7f9; border:1px solid var(--line);
           border-radius:6px; padding:8px 10px; white-space:pre-wrap; margin:0; }
footer { color:var(--muted); font-size:12px; text-align:center; margin-top:10px; }
"""

SEEK_SCRIPT = """
document.querySelectorAll('[data-seek]').forEach(function (el) {
  el.addEventListener('click', function () {
    var v = document.getElementById('review');
    if (!v) { return; }
    var t = parseFloat(el.dataset.seek), src = el.dataset.src;
    if (src && v.getAttribute('src') !== src) {  // a run with one video per start: switch files
      v.addEventListener('loadedmetadata', function () { v.currentTime = t; }, {once: true});
      v.setAttribute('src', src);
      v.load();
    } else {
      v.currentTime = t;
    }
  });
});
"""

FILTER_SCRIPT = """
(function () {
  var box = document.getElementById('filter'), shown = document.getElementById('shown');
  var rows = Array.from(document.querySelectorAll('#runs tr')).slice(1);
  function apply() {
    var words = box.value.toLowerCase().split(/\\s+/).filter(Boolean), n = 0;
    rows.forEach(function (r) {
      var text = r.textContent.toLowerCase();
      var ok = words.every(function (w) { return text.indexOf(w) >= 0; });
      r.style.display = ok ? '' : 'none';
      n += ok ? 1 : 0;
    });
    shown.textContent = words.length ? n + ' of ' + rows.length + ' shown' : '';
  }
  box.addEventListener('input', apply);
  apply();
})();
"""

REPORT = Template("""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>$title</title>
<style>$style</style></head>
<body>
<header class="top"><h1>$title</h1><div class="sub">$subtitle &middot; <a href="../index.html">all runs</a></div></header>
<main>
<section id="header"><h2>Run</h2><dl class="meta">$meta</dl></section>
$video
$grid
<section id="overview"><h2>Board overview</h2>
<p class="note">Facing the board: each start's executed pen path (solid) and the field's own RK4 rollout from it (dashed),
in one colour per start; demonstrations faint; pushes as arrows; starts that did not converge crossed.</p>
<figure><img src="report/overview.png" alt="board overview"></figure></section>
<section id="starts"><h2>Per start</h2>$table_note<div class="tablewrap"><table>$table</table></div>$skipped</section>
<section id="time"><h2>Against time</h2>
<p class="note">From the start of each field phase: distance to the goal (log axis; dotted: the convergence tolerance),
pen speed on the board, height above the calibrated plane, and the fastest joint as a fraction of its URDF limit
(dotted: the controller's cap).</p>
<figure><img src="report/time.png" alt="distance, speed, height and joint speed against time"></figure></section>
<section id="energy"><h2>V along each executed path</h2>$energy</section>
$model
<section id="timing"><h2>Control-step time</h2>
<p class="note">Every field-phase control tick ($control_hz): the whole step and its parts (field evaluation, Pinocchio FK + Jacobian,
damped least-squares solve).</p><figure><img src="report/timing.png" alt="control-step time histogram"></figure></section>
<footer>written by robot_app $version &middot; rebuild with <code>python -m robot_app report $folder</code></footer>
</main>
<script>$script</script>
</body></html>
""")

# Marks an index this program wrote; `write_index` replaces no other index.html (a hand-written one is kept).
INDEX_MARKER = '<meta name="generator" content="robot_app runs index">'

INDEX = Template("""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
$marker
<title>robot_app runs</title>
<style>$style</style></head>
<body>
<header class="top"><h1>Runs</h1><div class="sub">$count in <code>$root</code>, newest first</div></header>
<main><section><p><label>Filter: <input id="filter" type="search" placeholder="run, model, method, shape, date"
 size="40" autofocus></label> <span id="shown" class="muted"></span></p>
<div class="tablewrap" style="max-height:none"><table id="runs">
<tr><th class="l">run</th><th class="l">model</th><th class="l">method</th><th class="l">shape</th>
<th class="l">date (UTC)</th><th>converged</th><th>worst final error (mm)</th><th class="l">video</th>
<th class="l">on the board</th></tr>
$rows
</table></div></section>
<footer>refreshed by every <code>execute</code> and by <code>python -m robot_app report --index $root</code></footer>
</main><script>$script</script></body></html>
""")


def esc(x) -> str:
    return escape(str(x), quote=True)


def meta_list(items) -> str:
    """``<dt>/<dd>`` pairs from (label, html) items (the html is trusted: build it with `esc`)."""
    return "".join(f"<dt>{esc(k)}</dt><dd>{v}</dd>" for k, v in items)


def badge(ok: bool, yes: str = "passed", no: str = "failed") -> str:
    return f'<span class="badge {"ok" if ok else "bad"}">{esc(yes if ok else no)}</span>'


def table(header, rows) -> str:
    """An HTML table from header labels and rows of (text, css class) cells; the first two columns left-aligned."""
    head = "".join(f'<th class="l">{esc(h)}</th>' if j < 2 else f"<th>{esc(h)}</th>" for j, h in enumerate(header))
    body = []
    for row in rows:
        cells = []
        for j, (text, cls) in enumerate(row):
            c = " ".join(x for x in (cls, "l" if j < 2 else "") if x)
            cells.append(f'<td class="{c}">{text}</td>' if c else f"<td>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return "<tr>" + head + "</tr>\n" + "\n".join(body)


def video_section(video_names, chapters) -> str:
    """The review video with one chapter button (``data-seek``) per start.

    chapters = (seconds, label, css colour) per start. With one file per start (`video_names`
    as long as `chapters`), each button also carries ``data-src`` and switches the player to its file.
    """
    per_start = len(video_names) > 1
    items = "".join(
        f'<li><button type="button" data-seek="{t:.3f}"'
        + (f' data-src="{esc(video_names[i])}"' if per_start else "")
        + f'><span class="sw" style="background:{c}"></span>'
        f'<span class="t">{int(t // 60)}:{t % 60:04.1f}</span>{esc(label)}</button></li>'
        for i, (t, label, c) in enumerate(chapters))
    return (f'<section id="video"><h2>Review video{"s, one per start" if per_start else ""}</h2><div class="videorow">'
            f'<video id="review" controls preload="auto" src="{esc(video_names[0])}"></video>'
            f'<ol class="chapters">{items}</ol></div>'
            f'<p class="note">Click a start to {"play its video" if per_start else "jump to it in the video"}.</p></section>')


def model_section(file_items: str, training_html: str, certificate_text: str) -> str:
    """Files (``<li>`` items), the training curve and the certificate's lines (escaped by the caller)."""
    return (f'<section id="model"><h2>Files, training and certificate</h2><ul class="files">{file_items}</ul>'
            f'<h3>Training</h3><p class="note">Loss of each training phase against iteration, from the model\'s '
            f'training log.</p>{training_html}'
            f'<h3>Stability certificate</h3><pre class="cert">{certificate_text}</pre></section>')


def grid_section(note: str) -> str:
    return (f'<section id="grid"><h2>Convergence map</h2><p class="note">{note}</p>'
            f'<figure><img src="report/grid_map.png" alt="convergence map"></figure></section>')
