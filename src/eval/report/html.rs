//! `report.html`: one page that needs nothing but itself — inline CSS, the figures as PNG
//! data URIs, the viewer's data as embedded JSON and plain JavaScript drawing it on a
//! canvas.
use super::tables::{escape, Table};
use super::viewer::ViewerSegment;
use super::{ReportError, ReportInput};
use crate::eval::cv::{EvalOptions, EvalReport};
use base64::Engine as _;
use std::fmt::Write;

/// The id of the `<script type="application/json">` element holding the viewer's data.
pub const VIEWER_DATA_ID: &str = "viewer-data";

/// One line on what was evaluated.
pub fn summary(r: &EvalReport, options: &EvalOptions, backend: &str) -> String {
    let seconds: f64 = r.stage_seconds.iter().map(|(_, s)| s).sum();
    format!(
        "leave-one-{}-out cross-validation: {} segments from {} files, {} gesture types \
         ({backend} backend, {seconds:.1} s); default method {}",
        options.cv.name(),
        r.segments,
        r.files,
        r.labels.len(),
        if r.default_method.is_empty() {
            "-"
        } else {
            &r.default_method
        }
    )
}

const STYLE: &str = r#"
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0; color: #222; background: #fafafa; }
header { background: #1f3b57; color: #fff; padding: 18px 28px; }
header h1 { margin: 0 0 6px 0; font-size: 24px; }
header code { color: #cfe3f7; font-size: 13px; }
main { padding: 10px 28px 40px 28px; max-width: 1500px; }
nav a { margin-right: 14px; color: #1f5f99; }
h2 { border-bottom: 2px solid #1f3b57; padding-bottom: 4px; margin-top: 34px; }
figure { margin: 18px 0; background: #fff; padding: 10px; border: 1px solid #ddd; display: inline-block; max-width: 100%; }
figure img { max-width: 100%; height: auto; display: block; }
figcaption { font-size: 14px; color: #444; max-width: 1200px; margin-top: 6px; }
section { margin: 14px 0 20px 0; }
section h3 { margin: 10px 0 6px 0; font-size: 16px; }
table { border-collapse: collapse; background: #fff; font-size: 14px; }
th, td { border: 1px solid #d4d4d4; padding: 3px 9px; }
th { background: #eef3f8; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
p.note { font-size: 13px; color: #555; margin: 4px 0; }
#viewer { background: #fff; border: 1px solid #ddd; padding: 12px; display: inline-block; }
#viewer .controls { margin-bottom: 8px; font-size: 14px; }
#viewer .controls > * { margin-right: 10px; vertical-align: middle; }
#viewer-info { font-size: 14px; margin: 6px 0; }
canvas { background: #fdfdfd; border: 1px solid #e3e3e3; }
"#;

/// The viewer: a segment selector, play/pause, a frame slider, and one canvas with the true
/// and the estimated hand side by side, from the palm (top row) and from the side (bottom).
const SCRIPT: &str = r#"
(function () {
  var segs = JSON.parse(document.getElementById('viewer-data').textContent);
  var canvas = document.getElementById('hand');
  var ctx = canvas.getContext('2d');
  var select = document.getElementById('segment');
  var play = document.getElementById('play');
  var slider = document.getElementById('frame');
  var info = document.getElementById('viewer-info');
  if (!segs.length) { info.textContent = 'No held-out segments were recorded.'; return; }
  segs.forEach(function (s, i) {
    var o = document.createElement('option');
    o.value = i;
    o.textContent = s.pick + ': ' + s.source + ' ' + s.side + ' frames ' + s.start + '-' + s.end +
      ' (' + (s.label || s.phase) + ', ' + s.error_deg.toFixed(1) + '\u00b0)';
    select.appendChild(o);
  });
  // `#segment=N` in the address opens segment N (a link to one case, a scripted screenshot).
  var wanted = /segment=(\d+)/.exec(window.location.hash);
  var current = wanted ? Math.min(+wanted[1], segs.length - 1) : 0;
  var frame = 0, playing = true, last = null, acc = 0;
  select.value = current;
  var views = [
    { name: 'palm view', axis: [0, 1] },
    { name: 'side view', axis: [2, 1] }
  ];
  var columns = [
    { name: 'true fingers', key: 'truth', color: '#1f77b4', ghost: 'estimate' },
    { name: 'estimated by fmgpu', key: 'estimate', color: '#e3650b', ghost: 'truth' }
  ];
  function drawHand(points, edges, view, cx, cy, scale, color, width) {
    ctx.strokeStyle = color; ctx.fillStyle = color; ctx.lineWidth = width;
    var a = view.axis;
    function px(p) { return [cx + p[a[0]] * scale, cy - p[a[1]] * scale]; }
    edges.forEach(function (e) {
      var p = px(points[e[0]]), q = px(points[e[1]]);
      ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
    });
    if (width > 2) {
      points.forEach(function (pt) {
        var p = px(pt);
        ctx.beginPath(); ctx.arc(p[0], p[1], 3, 0, 2 * Math.PI); ctx.fill();
      });
    }
  }
  function draw() {
    var s = segs[current];
    var n = s.truth.length;
    var f = Math.min(frame, n - 1);
    var w = canvas.width / 2, h = canvas.height / 2;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    views.forEach(function (view, r) {
      columns.forEach(function (col, c) {
        var x0 = c * w, y0 = r * h;
        ctx.strokeStyle = '#ddd'; ctx.lineWidth = 1; ctx.strokeRect(x0 + 0.5, y0 + 0.5, w - 1, h - 1);
        var scale = Math.min(w, h) * 0.72;
        var cx = x0 + w / 2, cy = y0 + h * 0.9;
        drawHand(s[col.ghost][f], s.edges, view, cx, cy, scale, 'rgba(120,120,120,0.35)', 2);
        drawHand(s[col.key][f], s.edges, view, cx, cy, scale, col.color, 4);
        ctx.fillStyle = '#222'; ctx.font = '15px sans-serif';
        ctx.fillText(col.name + ' \u2014 ' + view.name, x0 + 10, y0 + 22);
        ctx.fillStyle = '#777'; ctx.font = '12px sans-serif';
        ctx.fillText('grey: the other hand, for comparison', x0 + 10, y0 + 40);
      });
    });
    slider.max = n - 1; slider.value = f;
    info.textContent = s.pick + ' \u2014 ' + s.source + ', ' + s.side + ' hand, frames ' + s.start +
      '\u2013' + s.end + ' (' + s.phase + (s.label ? ', ' + s.label : '') +
      (s.estimated_label && s.estimated_label !== s.label ? ', estimated ' + s.estimated_label : '') +
      '): finger error ' + s.error_deg.toFixed(2) + '\u00b0 \u2014 frame ' + (f + 1) + ' of ' + n;
  }
  function tick(t) {
    if (last === null) last = t;
    var dt = (t - last) / 1000; last = t;
    if (playing) {
      var s = segs[current];
      acc += dt * (s.fps > 0 ? s.fps : 60);
      var steps = Math.floor(acc);
      if (steps > 0) { acc -= steps; frame = (frame + steps) % s.truth.length; draw(); }
    }
    window.requestAnimationFrame(tick);
  }
  select.addEventListener('change', function () { current = +select.value; frame = 0; draw(); });
  play.addEventListener('click', function () {
    playing = !playing; play.textContent = playing ? 'Pause' : 'Play';
  });
  slider.addEventListener('input', function () { frame = +slider.value; playing = false; play.textContent = 'Play'; draw(); });
  draw();
  window.requestAnimationFrame(tick);
})();
"#;

/// The page.
pub fn page(
    input: &ReportInput<'_>,
    tables: &[Table],
    plots: &[(String, Vec<u8>, String)],
    viewer: &[ViewerSegment],
) -> Result<String, ReportError> {
    let r = input.report;
    let mut out = String::with_capacity(1 << 20);
    out.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
    out.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">");
    out.push_str("<title>fmgpu evaluation</title><style>");
    out.push_str(STYLE);
    out.push_str("</style></head><body>\n<header><h1>fmgpu evaluation</h1>");
    let _ = write!(
        out,
        "<div>{}</div><code>{}</code></header>\n<main>",
        escape(&summary(r, input.options, &input.backend)),
        escape(&input.command)
    );
    out.push_str(
        "<nav><a href=\"#viewer-section\">Hand viewer</a><a href=\"#figures\">Figures</a>\
         <a href=\"#tables\">Tables</a></nav>\n",
    );
    out.push_str("<h2 id=\"viewer-section\">Before/after hand viewer</h2>");
    out.push_str(
        "<p class=\"note\">Held-out segments of the default method (its best, median and \
         worst by finger error): the true finger motion and the one fmgpu synthesised, posed \
         on the take's own hand skeleton relative to the wrist.</p>",
    );
    out.push_str(
        "<div id=\"viewer\"><div class=\"controls\"><label>Segment <select id=\"segment\">\
         </select></label><button id=\"play\" type=\"button\">Pause</button><label>Frame \
         <input id=\"frame\" type=\"range\" min=\"0\" max=\"0\" value=\"0\"></label></div>\
         <canvas id=\"hand\" width=\"1200\" height=\"760\"></canvas>\
         <div id=\"viewer-info\"></div></div>\n",
    );
    out.push_str("<h2 id=\"figures\">Figures</h2>\n");
    let b64 = base64::engine::general_purpose::STANDARD;
    for (name, png, caption) in plots {
        let _ = writeln!(
            out,
            "<figure id=\"{}\"><img alt=\"{}\" src=\"data:image/png;base64,{}\"><figcaption>{}</figcaption></figure>",
            escape(name.trim_end_matches(".png")),
            escape(caption),
            b64.encode(png),
            escape(caption)
        );
    }
    out.push_str("<h2 id=\"tables\">Tables</h2>\n");
    for t in tables {
        out.push_str(&t.html());
    }
    // `</` inside the JSON would end the script element: `<\/` is the same JSON string.
    let data = serde_json::to_string(viewer)?.replace("</", "<\\/");
    let _ = write!(
        out,
        "</main>\n<script type=\"application/json\" id=\"{VIEWER_DATA_ID}\">{data}</script>\n<script>{SCRIPT}</script>\n</body></html>\n"
    );
    Ok(out)
}
