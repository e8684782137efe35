/* cellsvc web UI: plain JS over the bearer-token API. The token lives in sessionStorage
 * (this tab only) and travels only in the Authorization header. */
(function () {
  "use strict";
  const KEY = "cellsvc.token";
  const $ = sel => document.querySelector(sel);
  const state = { jobs: [], selected: null, timer: null, blobUrls: [] };

  function esc(s) {
    return String(s).replace(/[&<>"']/g, c => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;",
      '"': "&quot;", "'": "&#39;" }[c]));
  }
  function token() { return sessionStorage.getItem(KEY); }

  async function api(path, opts) {
    opts = opts || {};
    const headers = Object.assign({ Authorization: "Bearer " + token() }, opts.headers || {});
    const r = await fetch(path, Object.assign({}, opts, { headers }));
    if (r.status === 401) { logout("Your token was refused; log in again."); throw new Error("401"); }
    if (!r.ok) {
      let detail = r.statusText;
      try { const p = await r.json(); detail = p.detail || p.title || JSON.stringify(p); } catch (e) { /* not JSON */ }
      throw new Error(`${r.status}: ${detail}`);
    }
    return r;
  }
  const getJSON = async path => (await api(path)).json();

  // ------------------------------------------------------------------ login
  function showLogin(msg) {
    $("#login").hidden = false; $("#app").hidden = true; $("#logout").hidden = true;
    $("#who").textContent = ""; $("#login-error").textContent = msg || "";
  }
  function logout(msg) {
    sessionStorage.removeItem(KEY);
    if (state.timer) clearInterval(state.timer);
    state.timer = null;
    showLogin(msg);
  }
  async function start() {
    try {
      const me = await getJSON("/v1/whoami");
      $("#who").textContent = `workspace ${me.workspace || ""}`;
    } catch (e) { if (String(e.message) !== "401") showLogin(e.message); return; }
    $("#login").hidden = true; $("#app").hidden = false; $("#logout").hidden = false;
    await Promise.all([refreshJobs(), refreshResources()]);
    if (state.timer) clearInterval(state.timer);
    state.timer = setInterval(() => { if (!document.hidden) refreshJobs(); }, 2000);
  }
  $("#login-form").addEventListener("submit", e => {
    e.preventDefault();
    sessionStorage.setItem(KEY, $("#token").value.trim());
    $("#token").value = "";
    start();
  });
  $("#logout").addEventListener("click", () => logout());

  // ------------------------------------------------------------------ lists
  function jobName(j) {
    if (j.payload && j.payload.name) return j.payload.name;
    const n = Object.keys(j.resources || {}).filter(r => r.startsWith("paths.")).length
      || ((j.payload && j.payload.paths) || []).length;
    return n ? `${n} paths` : "";
  }
  function fmtTime(t) { return t ? new Date(t * 1000).toLocaleString() : "–"; }
  async function refreshJobs() {
    // the 50 newest top-level jobs: child jobs (placement candidate evaluations, dozens per
    // commissioning job) are skipped, paging on until enough (at most 5 pages) are found
    const top = [];
    try {
      let cursor = null;
      for (let i = 0; i < 5 && top.length < 50; i++) {
        const page = await getJSON("/v1/jobs?limit=200" + (cursor ? "&cursor=" + encodeURIComponent(cursor) : ""));
        top.push(...page.items.filter(j => !j.parent_id));
        cursor = page.next_cursor;
        if (!cursor) break;
      }
    } catch (e) { $("#live").textContent = "offline"; return; }
    $("#live").textContent = "live";
    state.jobs = top.slice(0, 50);
    const tb = $("#jobs tbody");
    tb.innerHTML = state.jobs.map(j => {
      const pct = Math.round((j.progress || 0) * 100);
      return `<tr data-id="${esc(j.id)}" class="${j.id === state.selected ? "sel" : ""}">
        <td><code>${esc(j.id.slice(0, 8))}</code></td><td>${esc(j.type)}</td>
        <td>${esc(jobName(j))}</td>
        <td><span class="state s-${esc(j.state)}">${esc(j.state)}</span></td>
        <td><progress max="100" value="${pct}"></progress> ${pct}%
          <span class="muted">${esc(j.progress_message || "")}</span></td>
        <td>${esc(fmtTime(j.created_at))}</td></tr>`;
    }).join("");
    $("#jobs-empty").hidden = state.jobs.length > 0;
    if (state.selected) {
      const j = state.jobs.find(x => x.id === state.selected);
      if (j && j.state !== state.selectedState) openJob(j.id, $("#preview").children.length > 0);
    }
  }
  $("#jobs tbody").addEventListener("click", e => {
    const tr = e.target.closest("tr[data-id]");
    if (tr) openJob(tr.dataset.id);
  });

  async function refreshResources() {
    const kinds = [["cells", "#cells", "#cell-select"], ["workpieces", "#workpieces",
      "#workpiece-select"], ["paths", "#paths", null]];
    await Promise.all(kinds.map(async ([plural, list, select]) => {
      let items = [];
      try { items = (await getJSON(`/v1/${plural}?limit=200`)).items; } catch (e) { return; }
      $(list).innerHTML = items.length ? items.map(r => {
        let extra = "";
        if (plural === "cells") extra = ` · ${esc(typeof r.body.robot === "string" ? r.body.robot : (r.body.robot || {}).name || "custom robot")}`;
        if (plural === "workpieces" && r.body.stats) extra = ` · ${r.body.stats.faces} faces`;
        if (plural === "paths") extra = ` · ${(r.body.poses || []).length} poses`;
        return `<li><b>${esc(r.name)}</b> <span class="muted">v${r.version}${extra}</span></li>`;
      }).join("") : "<li class='muted'>none</li>";
      if (select) $(select).innerHTML = items.map(r =>
        `<option value="${esc(r.id)}">${esc(r.name)} (v${r.version})</option>`).join("");
    }));
  }

  // ------------------------------------------------------------------ a job
  function revokeBlobs() { state.blobUrls.forEach(u => URL.revokeObjectURL(u)); state.blobUrls = []; }
  async function openJob(id, keepPreview) {
    state.selected = id;
    document.querySelectorAll("#jobs tr").forEach(tr => tr.classList.toggle("sel", tr.dataset.id === id));
    const j = await getJSON(`/v1/jobs/${encodeURIComponent(id)}`);
    state.selectedState = j.state;
    $("#job-card").hidden = false;
    $("#job-title").innerHTML = `<code>${esc(j.id)}</code> <span class="state s-${esc(j.state)}">${esc(j.state)}</span>`;
    let info = `<p>${esc(j.type)} · ${esc(jobName(j))} · attempts ${j.attempts}/${j.max_attempts}` +
      ` · ${esc(j.progress_message || "")}</p>`;
    if (j.error) info += `<div class="failure"><b>${esc(j.error.title || j.error.type || "error")}</b>: ${esc(j.error.detail || j.error.message || JSON.stringify(j.error))}</div>`;
    const s = j.result && j.result.summary;
    if (s) {
      const bits = [];
      if (s.cycle_time_s !== undefined) bits.push(`cycle ${Number(s.cycle_time_s).toFixed(2)} s`);
      if (s.min_joint_margin !== undefined) bits.push(`joint margin ${Number(s.min_joint_margin).toFixed(3)}`);
      if (s.planner) bits.push(`planner ${esc(s.planner)}`);
      info += `<p class="muted">${bits.join(" · ")}</p>`;
    }
    const r = j.result;
    if (r && Array.isArray(r.paths)) {  // a commissioning result
      const ok = r.paths.filter(p => p.executable).length;
      const prop = (x, what) => x ? `${what} ${x.found ? "found" : "not found"}` : "";
      info += `<p class="muted">${ok} of ${r.paths.length} paths executable as is · ` +
        `${[prop(r.tcp_proposal, "TCP change"), prop(r.base_proposal, "base change")].filter(Boolean).join(" · ")}</p>`;
    }
    $("#job-info").innerHTML = info;
    const arts = (await getJSON(`/v1/jobs/${encodeURIComponent(id)}/artifacts`)).items;
    $("#artifacts").innerHTML = arts.length ? "<table>" + arts.map((a, i) =>
      `<tr><td><code>${esc(a.name)}</code></td><td class="muted">${(a.size / 1024).toFixed(1)} kB</td>
       <td><button type="button" data-view="${i}">view</button></td>
       <td><button type="button" data-download="${i}">download</button></td></tr>`).join("") + "</table>"
      : "<p class='muted'>No files yet.</p>";
    $("#artifacts").onclick = e => {
      const v = e.target.dataset.view, d = e.target.dataset.download;
      if (v !== undefined) viewArtifact(id, arts[Number(v)]);
      if (d !== undefined) downloadArtifact(id, arts[Number(d)]);
    };
    if (!keepPreview) {
      revokeBlobs(); $("#preview").innerHTML = "";
      const report = arts.find(a => /_report\.html$|^commissioning\.html$/.test(a.name));
      if (report) viewArtifact(id, report);
    }
  }
  async function fetchArtifact(jobId, a) {
    const r = await api(`/v1/jobs/${encodeURIComponent(jobId)}/artifacts/${encodeURIComponent(a.name)}`);
    return r.blob();
  }
  async function downloadArtifact(jobId, a) {
    const url = URL.createObjectURL(await fetchArtifact(jobId, a));
    const link = document.createElement("a");
    link.href = url; link.download = a.name; document.body.appendChild(link); link.click();
    link.remove(); setTimeout(() => URL.revokeObjectURL(url), 10000);
  }
  async function viewArtifact(jobId, a) {
    revokeBlobs();
    const blob = await fetchArtifact(jobId, a);
    const pv = $("#preview");
    const name = a.name.toLowerCase();
    if (name.endsWith(".html")) {
      const url = URL.createObjectURL(new Blob([blob], { type: "text/html" }));
      state.blobUrls.push(url);
      // sandboxed without allow-same-origin: the report's scripts run in an opaque origin
      pv.innerHTML = `<h3>${esc(a.name)}</h3><iframe class="report" sandbox="allow-scripts" title="${esc(a.name)}"></iframe>`;
      pv.querySelector("iframe").src = url;
    } else if (name.endsWith(".png")) {
      const url = URL.createObjectURL(blob); state.blobUrls.push(url);
      pv.innerHTML = `<h3>${esc(a.name)}</h3><img class="artifact" alt="${esc(a.name)}">`;
      pv.querySelector("img").src = url;
    } else {
      let text = await blob.text();
      const lines = text.split("\n");
      let note = "";
      if (lines.length > 3000) { text = lines.slice(0, 3000).join("\n"); note = `<p class="muted">First 3,000 of ${lines.length.toLocaleString()} lines; download for the rest.</p>`; }
      if (name.endsWith(".json")) { try { text = JSON.stringify(JSON.parse(text), null, 1).slice(0, 400000); } catch (e) { /* keep */ } }
      const lang = /\.(src|dat|sub)$/.test(name) ? "krl" : name.endsWith(".java") ? "java" : "plain";
      pv.innerHTML = `<h3>${esc(a.name)}</h3>${note}<pre class="code lang-${lang}"><code>${highlight(text, lang)}</code></pre>`;
    }
  }

  // ------------------------------------------------------------------ syntax highlighting
  const KRL_KW = new Set(("DEF END DEFDAT ENDDAT DEFFCT ENDFCT DECL GLOBAL PUBLIC PTP LIN CIRC " +
    "SPTP SLIN SCIRC PTP_REL LIN_REL IF THEN ELSE ENDIF FOR TO STEP ENDFOR WHILE ENDWHILE " +
    "REPEAT UNTIL LOOP ENDLOOP WAIT SEC TIME_BLOCK HALT RETURN GOTO CONTINUE INTERRUPT TRIGGER " +
    "WHEN DISTANCE DELAY DO WITH C_PTP C_DIS C_VEL C_ORI C_SPL TRUE FALSE AND OR NOT EXOR " +
    "E6AXIS E6POS AXIS POS FRAME INT REAL BOOL CHAR SIGNAL STRUC ENUM BAS IMPORT IS").split(" "));
  const JAVA_KW = new Set(("abstract boolean break byte case catch char class continue default do " +
    "double else enum extends final finally float for if implements import instanceof int " +
    "interface long new package private protected public return short static super switch this " +
    "throw throws try void volatile while true false null var").split(" "));
  function highlight(text, lang) {
    if (lang === "plain") return esc(text);
    const kw = lang === "krl" ? KRL_KW : JAVA_KW;
    const re = lang === "krl"
      ? /(;[^\n]*)|("[^"\n]*")|(\$[A-Za-z_][A-Za-z0-9_]*)|(\b-?\d+(?:\.\d+)?(?:E[-+]?\d+)?\b)|([A-Za-z_][A-Za-z0-9_]*)|(&[^\n]*)/gi
      : /(\/\/[^\n]*|\/\*[\s\S]*?\*\/)|("(?:[^"\\\n]|\\.)*")|(@[A-Za-z_][A-Za-z0-9_.]*)|(\b\d+(?:\.\d+)?[dDfFlL]?\b)|([A-Za-z_][A-Za-z0-9_]*)/g;
    let out = "", last = 0, m;
    while ((m = re.exec(text)) !== null) {
      out += esc(text.slice(last, m.index));
      const t = esc(m[0]);
      if (m[1] || m[6]) out += `<span class="c">${t}</span>`;
      else if (m[2]) out += `<span class="s">${t}</span>`;
      else if (m[3]) out += `<span class="v">${t}</span>`;
      else if (m[4]) out += `<span class="n">${t}</span>`;
      else if (kw.has(lang === "krl" ? m[5].toUpperCase() : m[5])) out += `<span class="k">${t}</span>`;
      else out += t;
      last = re.lastIndex;
    }
    return out + esc(text.slice(last));
  }

  // ------------------------------------------------------------------ submit
  async function upload(path, file, extra) {
    const fd = new FormData();
    fd.append("file", file); for (const k in extra) fd.append(k, extra[k]);
    return (await api(path, { method: "POST", body: fd })).json();
  }
  // A cell file is either a resource as README's examples/cells hold it ({name, body: the
  // cell}) or a bare cell: wrap only the bare one (wrapping a resource again made its cell
  // the body's "body" and the API answered "body.robot: Field required").
  function cellResource(doc, filename) {
    const isResource = doc && typeof doc === "object" && doc.body && typeof doc.body === "object"
      && !("robot" in doc);
    if (isResource) return { name: doc.name || doc.body.name || filename.replace(/\.json$/i, ""), body: doc.body };
    return { name: (doc && doc.name) || filename.replace(/\.json$/i, ""), body: doc };
  }
  $("#submit-form").addEventListener("submit", async e => {
    e.preventDefault();
    const f = e.target, msg = $("#submit-msg");
    msg.className = ""; msg.textContent = "submitting…";
    try {
      let cellId = f.cell.value;
      if (f.cell_file.files[0]) {
        const r = await api("/v1/cells", { method: "POST", headers: { "Content-Type": "application/json" },
          body: JSON.stringify(cellResource(JSON.parse(await f.cell_file.files[0].text()),
            f.cell_file.files[0].name)) });
        cellId = (await r.json()).id;
      }
      let wpId = f.workpiece.value;
      if (f.mesh_file.files[0]) {
        const file = f.mesh_file.files[0];
        wpId = (await upload("/v1/workpieces", file, { name: file.name.replace(/\.[^.]+$/, ""), units: f.units.value })).id;
      }
      if (!cellId) throw new Error("choose or upload a cell");
      if (!wpId) throw new Error("choose or upload a workpiece mesh");
      const pattern = f.svg_file.files[0] ? { svg: await f.svg_file.files[0].text() } : { generate: f.pattern.value };
      const targets = [...f.querySelectorAll("input[name=targets]:checked")].map(x => x.value);
      const job = { type: "pipeline", payload: { name: f.name.value, pattern, process: f.process.value,
        planner: f.planner.value, targets: targets.length ? targets : ["kuka_krl"] },
      resources: { cell: { kind: "cell", id: cellId }, workpiece: { kind: "workpiece", id: wpId } } };
      const r = await api("/v1/jobs", { method: "POST", headers: { "Content-Type": "application/json" },
        body: JSON.stringify(job) });
      const j = await r.json();
      msg.textContent = `submitted job ${j.id.slice(0, 8)}`;
      await Promise.all([refreshJobs(), refreshResources()]);
      openJob(j.id);
    } catch (err) { msg.className = "err"; msg.textContent = err.message; }
  });

  window.cellsvcUI = { refreshJobs, openJob, state };
  if (token()) start(); else showLogin();
})();
