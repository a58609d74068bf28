//! HTML pieces of the site: escaping, the page shell (inline style and script, a content
//! security policy that allows no request), tables and small SVG charts.
use std::fmt::Write as _;

use crate::analysis::report::TextTable;
use crate::float;

/// `s` with `& < > " '` escaped, for text and attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// `s` percent-encoded for a relative URL path (`/` kept).
pub fn url_path(s: &str) -> String {
    let mut out = String::new();
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

/// JSON for a `<script type="application/json">` block: `<` escaped so that no `</script>`
/// can end it early.
pub fn json_script(id: &str, value: &serde_json::Value) -> String {
    let text = serde_json::to_string(value)
        .unwrap_or_else(|_| "null".into())
        .replace('<', "\\u003c");
    format!(
        "<script type=\"application/json\" id=\"{}\">{text}</script>\n",
        esc(id)
    )
}

/// The content security policy of every page: nothing may be fetched (no network, no file
/// other than the page); only the page's own inline style and script run.
pub const CSP: &str =
    "default-src 'none'; style-src 'unsafe-inline'; script-src 'unsafe-inline'; img-src data:; base-uri 'none'";

const STYLE: &str = r#"
:root { --fg: #1b1f24; --muted: #59636e; --line: #d0d7de; --bg2: #f6f8fa; --accent: #0b5cad; --bad: #b42318; --good: #1a7f37; }
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: var(--fg); margin: 0; }
header { background: #0d2a4a; color: #fff; padding: 0.5rem 1.2rem; display: flex; gap: 1.5rem; align-items: baseline; }
header a { color: #fff; text-decoration: none; font-weight: 600; }
header .where { color: #b8c7d9; font-size: 0.85rem; }
main { padding: 0.8rem 1.2rem 3rem; max-width: 1500px; }
h1 { font-size: 1.45rem; margin: 0.6rem 0; }
h2 { font-size: 1.15rem; margin: 1.6rem 0 0.5rem; border-bottom: 1px solid var(--line); padding-bottom: 0.2rem; }
h3 { font-size: 1rem; margin: 1rem 0 0.4rem; }
a { color: var(--accent); }
table { border-collapse: collapse; margin: 0.4rem 0 0.8rem; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid var(--line); padding: 0.25rem 0.55rem; text-align: left; vertical-align: top; }
th { background: var(--bg2); font-weight: 600; }
td.num, th.num { text-align: right; }
tr.differs td { background: #fff8c5; }
table.sortable th { cursor: pointer; user-select: none; white-space: nowrap; }
td.over { min-width: 16rem; max-width: 30rem; overflow-wrap: anywhere; }
td.over code { font-size: 0.78em; color: var(--muted); }
table.sortable th[aria-sort="ascending"]::after { content: " \25B2"; font-size: 0.7em; }
table.sortable th[aria-sort="descending"]::after { content: " \25BC"; font-size: 0.7em; }
.status-ok { color: var(--good); font-weight: 600; }
.status-failed, .status-interrupted { color: var(--bad); font-weight: 600; }
.muted { color: var(--muted); }
.error { border: 1px solid var(--bad); background: #fff1f0; padding: 0.5rem 0.8rem; color: var(--bad); }
.facts { display: grid; grid-template-columns: max-content auto; gap: 0.15rem 1rem; margin: 0.4rem 0 1rem; }
.facts dt { color: var(--muted); }
.facts dd { margin: 0; }
.figs { display: flex; flex-wrap: wrap; gap: 1rem; align-items: flex-start; }
.figs > figure { flex: 1 1 520px; max-width: 700px; }
.figs > figure svg { width: 100%; }
figure { margin: 0.4rem 0; border: 1px solid var(--line); padding: 0.3rem; background: #fff; max-width: 100%; width: fit-content; }
.scroll { overflow-x: auto; }
figure svg { max-width: 100%; height: auto; display: block; }
figcaption { font-size: 0.85rem; color: var(--muted); padding: 0.2rem 0.3rem; }
.side { display: flex; flex-wrap: wrap; gap: 1.5rem; align-items: flex-start; }
.tools { display: flex; gap: 0.8rem; align-items: center; margin: 0.5rem 0; flex-wrap: wrap; }
.tools input[type=search] { padding: 0.3rem 0.5rem; min-width: 22rem; border: 1px solid var(--line); border-radius: 4px; }
button { padding: 0.3rem 0.9rem; border: 1px solid var(--accent); background: var(--accent); color: #fff; border-radius: 4px; cursor: pointer; }
pre { background: var(--bg2); padding: 0.5rem; overflow-x: auto; font-size: 0.85rem; max-height: 30rem; }
code { font-size: 0.9em; }
details { margin: 0.3rem 0; }
.nowrap { white-space: nowrap; }
"#;

/// Sorting (click a header) and filtering (`input[data-filter=ID]`) of tables; the tables
/// read the same without it.
const SCRIPT: &str = r#"
(function () {
  function key(cell) {
    var v = cell.getAttribute('data-v');
    if (v === null) v = cell.textContent.trim();
    var n = parseFloat(v);
    return (v !== '' && isFinite(n) && /^[-+]?[0-9.eE+-]+$/.test(v)) ? n : v.toLowerCase();
  }
  document.querySelectorAll('table.sortable').forEach(function (table) {
    var heads = table.tHead ? table.tHead.rows[0].cells : [];
    Array.prototype.forEach.call(heads, function (th, col) {
      if (th.hasAttribute('data-nosort')) return;
      th.setAttribute('tabindex', '0');
      th.title = 'sort';
      function sort() {
        var asc = th.getAttribute('aria-sort') !== 'ascending';
        Array.prototype.forEach.call(heads, function (h) { h.removeAttribute('aria-sort'); });
        th.setAttribute('aria-sort', asc ? 'ascending' : 'descending');
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = key(a.cells[col]), y = key(b.cells[col]);
          if (typeof x !== typeof y) { x = String(x); y = String(y); }
          return (x < y ? -1 : x > y ? 1 : 0) * (asc ? 1 : -1);
        });
        rows.forEach(function (r) { body.appendChild(r); });
      }
      th.addEventListener('click', sort);
      th.addEventListener('keydown', function (e) { if (e.key === 'Enter') sort(); });
    });
  });
  document.querySelectorAll('input[data-filter]').forEach(function (input) {
    var table = document.getElementById(input.getAttribute('data-filter'));
    var count = document.getElementById(input.getAttribute('data-filter') + '-count');
    function apply() {
      var terms = input.value.toLowerCase().split(/\s+/).filter(Boolean);
      var shown = 0;
      Array.prototype.forEach.call(table.tBodies[0].rows, function (r) {
        var text = r.textContent.toLowerCase();
        var ok = terms.every(function (t) { return text.indexOf(t) >= 0; });
        r.hidden = !ok;
        if (ok) shown++;
      });
      if (count) count.textContent = shown + ' of ' + table.tBodies[0].rows.length + ' runs shown';
    }
    input.addEventListener('input', apply);
    apply();
  });
})();
"#;

/// A whole page: `title`, the link to the index (`root` is the path from the page to the
/// site's root, `""` or `"../"`), `body`, and `script` after the shared one.
pub fn page(title: &str, root: &str, store: &str, body: &str, script: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
<meta http-equiv=\"Content-Security-Policy\" content=\"{csp}\">\n\
<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
<meta name=\"generator\" content=\"mpcbo site\">\n\
<title>{title}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n\
<header><a href=\"{root}index.html\">mpcbo runs</a><a href=\"{root}compare.html\">compare</a>\
<span class=\"where\">store {store}</span></header>\n<main>\n{body}\n</main>\n\
<script>{SCRIPT}</script>\n{script}</body>\n</html>\n",
        csp = CSP,
        title = esc(title),
        store = esc(store),
    )
}

/// The shared style and script of every page: part of each run page's hash, so that a
/// change of either redraws every page.
pub const LAYOUT_DIGEST_INPUT: [&str; 2] = [STYLE, SCRIPT];

/// Whether a cell reads as a number (right-aligned).
fn numeric(s: &str) -> bool {
    let t = s.trim_end_matches(" %").trim();
    !t.is_empty() && t.parse::<f64>().is_ok()
}

/// A [`TextTable`] as an HTML table with id `id`; Markdown code spans (`` `x` ``) become
/// `<code>`.
pub fn text_table(id: &str, t: &TextTable) -> String {
    let mut h = format!("<table id=\"{}\">\n<thead><tr>", esc(id));
    for c in &t.header {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr></thead>\n<tbody>\n");
    for r in &t.rows {
        h.push_str("<tr>");
        for c in r {
            let class = if numeric(c) { " class=\"num\"" } else { "" };
            let _ = write!(h, "<td{class}>{}</td>", code_spans(c));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</tbody></table>\n");
    h
}

/// `s` escaped, with `` `x` `` spans as `<code>x</code>`.
pub fn code_spans(s: &str) -> String {
    let parts: Vec<&str> = s.split('`').collect();
    if parts.len() < 3 || parts.len().is_multiple_of(2) {
        return esc(s);
    }
    parts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            if i % 2 == 1 {
                format!("<code>{}</code>", esc(p))
            } else {
                esc(p)
            }
        })
        .collect()
}

/// An SVG figure (from plotters or [`bars`]) in a `<figure>` with a caption; anything before
/// the `<svg` element (an XML declaration) is dropped.
pub fn figure(svg: &str, caption: &str) -> String {
    let start = svg.find("<svg").unwrap_or(0);
    format!(
        "<figure>{}<figcaption>{}</figcaption></figure>\n",
        &svg[start..],
        esc(caption)
    )
}

/// One bar of [`bars`]: label, value, optional +- spread.
pub struct Bar {
    pub label: String,
    pub value: f64,
    pub spread: Option<f64>,
}

/// A horizontal bar chart with error bars (mean +- sd) and an optional reference line (the
/// paper's value), as SVG.
pub fn bars(title: &str, unit: &str, bars: &[Bar], reference: Option<(f64, &str)>) -> String {
    let label_w = 330.0;
    let plot_w = 520.0;
    let row_h = 26.0;
    let top = 46.0;
    let height = top + row_h * bars.len() as f64 + 50.0;
    let width = label_w + plot_w + 70.0;
    let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    let mut lo: f64 = 0.0;
    let mut hi: f64 = 0.0;
    for b in bars {
        let s = finite(b.spread.unwrap_or(0.0));
        lo = lo.min(finite(b.value) - s);
        hi = hi.max(finite(b.value) + s);
    }
    if let Some((r, _)) = reference {
        lo = lo.min(r);
        hi = hi.max(r);
    }
    if hi - lo < 1e-9 {
        hi = lo + 1.0;
    }
    let pad = (hi - lo) * 0.05;
    let (lo, hi) = (lo - pad, hi + pad);
    let x = |v: f64| label_w + (finite(v) - lo) / (hi - lo) * plot_w;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\" font-family=\"sans-serif\" font-size=\"13\">\
<text x=\"{}\" y=\"22\" font-size=\"16\" text-anchor=\"middle\">{}</text>",
        width / 2.0,
        esc(title)
    );
    // axis with ticks
    let axis_y = top + row_h * bars.len() as f64 + 4.0;
    let step = nice_step((hi - lo) / 6.0);
    let mut t = (lo / step).ceil() * step;
    while t <= hi + 1e-12 {
        let _ = write!(
            s,
            "<line x1=\"{0:.1}\" y1=\"{top}\" x2=\"{0:.1}\" y2=\"{axis_y}\" stroke=\"#e3e6ea\"/>\
<text x=\"{0:.1}\" y=\"{1}\" text-anchor=\"middle\" fill=\"#59636e\">{2}</text>",
            x(t),
            axis_y + 16.0,
            trim_num(t)
        );
        t += step;
    }
    let _ = write!(
        s,
        "<line x1=\"{0:.1}\" y1=\"{top}\" x2=\"{0:.1}\" y2=\"{axis_y}\" stroke=\"#59636e\"/>\
<text x=\"{1}\" y=\"{2}\" text-anchor=\"middle\">{3}</text>",
        x(0.0),
        label_w + plot_w / 2.0,
        axis_y + 36.0,
        esc(unit)
    );
    for (i, b) in bars.iter().enumerate() {
        let y = top + row_h * i as f64;
        let (x0, x1) = (x(0.0), x(b.value));
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>\
<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#4c78a8\" fill-opacity=\"0.75\"><title>{}: {}</title></rect>",
            label_w - 8.0,
            y + row_h * 0.65,
            esc(&b.label),
            x0.min(x1),
            y + 4.0,
            (x1 - x0).abs(),
            row_h - 8.0,
            esc(&b.label),
            trim_num(b.value)
        );
        if let Some(sd) = b.spread.filter(|v| v.is_finite() && *v > 0.0) {
            let (a, c, m) = (x(b.value - sd), x(b.value + sd), y + row_h / 2.0);
            let _ = write!(
                s,
                "<path d=\"M{a:.1} {m:.1}H{c:.1}M{a:.1} {:.1}V{:.1}M{c:.1} {:.1}V{:.1}\" stroke=\"#1b1f24\" stroke-width=\"1.5\"/>",
                m - 5.0,
                m + 5.0,
                m - 5.0,
                m + 5.0
            );
        }
    }
    if let Some((r, label)) = reference {
        let _ = write!(
            s,
            "<line x1=\"{0:.1}\" y1=\"{1}\" x2=\"{0:.1}\" y2=\"{axis_y}\" stroke=\"#d62728\" stroke-width=\"2\" stroke-dasharray=\"6 4\"/>\
<text x=\"{0:.1}\" y=\"{2}\" text-anchor=\"middle\" fill=\"#d62728\">{3}</text>",
            x(r),
            top - 4.0,
            top - 8.0,
            esc(label)
        );
    }
    s.push_str("</svg>");
    s
}

/// A round tick step near `raw` (1, 2 or 5 times a power of ten).
fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let p = float::pow(10f64, float::log10(raw).floor());
    let m = raw / p;
    p * if m < 1.5 {
        1.0
    } else if m < 3.5 {
        2.0
    } else if m < 7.5 {
        5.0
    } else {
        10.0
    }
}

/// A number with at most 3 decimals and no trailing zeros.
pub fn trim_num(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_urls() {
        assert_eq!(
            esc("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        assert_eq!(url_path("../st age/k.parquet"), "../st%20age/k.parquet");
        let j = json_script("d", &serde_json::json!({"x": "</script><b>"}));
        assert!(!j[..j.len() - 10].contains("</script><b>"), "{j}");
        assert_eq!(code_spans("`a<b` c"), "<code>a&lt;b</code> c");
        assert_eq!(code_spans("a ` b"), "a ` b");
    }

    #[test]
    fn numbers_and_ticks() {
        assert_eq!(trim_num(20.7), "20.7");
        assert_eq!(trim_num(-0.0001), "0");
        assert_eq!(nice_step(3.3), 2.0);
        assert_eq!(nice_step(4.0), 5.0);
        assert_eq!(nice_step(0.12), 0.1);
        assert!(numeric("7.2 %") && numeric("293") && !numeric("7.2 % (5.6 to 8.7)"));
    }

    #[test]
    fn bars_draw_one_rect_per_bar_and_the_reference() {
        let b = [
            Bar {
                label: "spec".into(),
                value: 6.1,
                spread: Some(1.0),
            },
            Bar {
                label: "authors-sim".into(),
                value: 20.2,
                spread: None,
            },
        ];
        let s = bars("t", "%", &b, Some((20.7, "paper")));
        assert_eq!(s.matches("<rect").count(), 2);
        assert_eq!(s.matches("stroke-dasharray").count(), 1);
        assert!(s.contains(">authors-sim<") && s.ends_with("</svg>"));
    }
}
