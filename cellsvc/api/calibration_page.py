"""A minimal page to upload measurement files (``GET /calibration``): plain JS over the
bearer-token API, like the web UI (same ``sessionStorage`` token key, so a token entered in
the UI is used here in the same tab; never in a URL). It calls
``POST /v1/calibration/{tcp,base,register}`` and ``POST /v1/calibration/rerun`` and renders
the residuals, verdict and conditioning with ``textContent`` only (no server text becomes
markup). The page carries no data and needs no auth."""

from __future__ import annotations

PAGE_CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
            "connect-src 'self'; img-src 'self' data:; object-src 'none'; base-uri 'none'; "
            "form-action 'none'; frame-ancestors 'none'")

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>cellsvc: commissioning in the cell</title>
<style>body{font:14px sans-serif;margin:1.5em;max-width:60em}label{display:block;margin:.3em 0}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}
.bad{color:#b00;font-weight:bold}.ok{color:#070}</style></head>
<body><h1>Commissioning in the cell</h1>
<p>Measurement files: CSV with a header, <code>X,Y,Z,A,B,C</code> (E6POS, mm/deg) or
<code>A1..A6</code> (deg); optional <code>label</code>, <code>role</code>,
<code>NX,NY,NZ</code>. <a href="/">web UI</a></p>
<fieldset><legend>Calibrate</legend>
<label>token <input id="token" type="password" size="40"></label>
<label>method <select id="method"><option>tcp</option><option>base</option>
<option>register</option></select></label>
<label>cell id <input id="cell" size="40"></label>
<label>workpiece id (register) <input id="workpiece" size="40"></label>
<label>frame <select id="frame"><option>flange</option><option>tcp</option></select></label>
<label>threshold mm <input id="threshold" value="0.5" size="6"></label>
<label>measurements <input id="file" type="file" accept=".csv,text/csv"></label>
<label><input id="apply" type="checkbox"> apply as a new cell version</label>
<button id="go" type="button">calibrate</button></fieldset>
<div id="out"></div>
<fieldset><legend>Re-plan a job on the measured cell</legend>
<label>job id <input id="of" size="40"></label>
<button id="rerun" type="button">rerun</button></fieldset>
<div id="rerun_out"></div>
<script src="/calibration/calibration.js"></script></body></html>
"""

SCRIPT = r"""(function () {
  "use strict";
  const KEY = "cellsvc.token";
  const $ = (s) => document.querySelector(s);
  $("#token").value = sessionStorage.getItem(KEY) || "";
  function el(tag, text, cls) {
    const e = document.createElement(tag);
    if (text !== undefined) e.textContent = String(text);
    if (cls) e.className = cls;
    return e;
  }
  function auth() {
    const t = $("#token").value.trim();
    sessionStorage.setItem(KEY, t);
    return {"Authorization": "Bearer " + t};
  }
  function problem(box, body) {
    box.appendChild(el("p", (body.title || "error") + ": " + (body.detail || "") +
                       (body.field ? " [" + body.field + "]" : ""), "bad"));
  }
  function render(box, out) {
    const r = out.result, v = r.verdict, k = r.kuka;
    box.appendChild(el("h3", r.kind + ": " + r.frame_name + " = X " + k.X.toFixed(3) +
      " Y " + k.Y.toFixed(3) + " Z " + k.Z.toFixed(3) + " A " + k.A.toFixed(3) +
      " B " + k.B.toFixed(3) + " C " + k.C.toFixed(3)));
    box.appendChild(el("p", v.message, v.ok ? "ok" : "bad"));
    const c = r.conditioning;
    box.appendChild(el("p", "conditioning: rank " + c.rank + "/" + c.n_unknowns +
      ", condition number " + Number(c.condition_number).toPrecision(3) +
      ", weak: " + ((c.weak_directions || []).join(", ") || "none")));
    const t = el("table");
    const h = el("tr"); h.appendChild(el("th", "row")); h.appendChild(el("th", "residual mm"));
    t.appendChild(h);
    r.residuals_mm.forEach(function (x, i) {
      const tr = el("tr");
      tr.appendChild(el("td", "row " + (i + 1)));
      tr.appendChild(el("td", x.toFixed(3), x > v.threshold_mm ? "bad" : "ok"));
      t.appendChild(tr);
    });
    box.appendChild(t);
    if (out.applied) box.appendChild(el("p", "applied: cell " + out.applied.cell +
      " version " + out.applied.version));
  }
  $("#go").addEventListener("click", async function () {
    const box = $("#out"); box.replaceChildren();
    const f = $("#file").files[0];
    if (!f) { box.appendChild(el("p", "choose a measurement file", "bad")); return; }
    const fd = new FormData();
    fd.append("file", f, f.name);
    ["cell", "workpiece", "frame"].forEach(function (n) {
      const x = $("#" + n).value.trim(); if (x) fd.append(n, x); });
    fd.append("threshold_mm", $("#threshold").value.trim() || "0.5");
    fd.append("apply", $("#apply").checked ? "true" : "false");
    const r = await fetch("/v1/calibration/" + $("#method").value,
                          {method: "POST", headers: auth(), body: fd});
    const body = await r.json();
    if (!r.ok) { problem(box, body); return; }
    render(box, body);
  });
  $("#rerun").addEventListener("click", async function () {
    const box = $("#rerun_out"); box.replaceChildren();
    const r = await fetch("/v1/calibration/rerun", {method: "POST",
      headers: Object.assign({"Content-Type": "application/json"}, auth()),
      body: JSON.stringify({of: $("#of").value.trim(), cell: $("#cell").value.trim()})});
    const body = await r.json();
    if (!r.ok) { problem(box, body); return; }
    box.appendChild(el("p", "rerun job " + body.id + " submitted (" + body.state +
      "); its report artifact is <name>_calibration.html"));
  });
})();
"""
