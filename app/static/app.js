// VoxelTrack's web page: sessions, uploads, runs, the 3D scene (viser, in an iframe), the view strip, the
// track table with edits and history, and exports. Plain browser JavaScript; talks to nothing but this server.
"use strict";

const $ = (sel) => document.querySelector(sel);
const BONES = [[0, 1], [0, 2], [0, 3], [3, 4], [4, 5], [0, 9], [9, 10], [10, 11], [2, 6], [6, 7], [7, 8], [2, 12], [12, 13], [13, 14]];
const TERMINAL = ["done", "failed", "cancelled", "interrupted"];
// Keys the 3D scene and this page share; viser prefixes the keys its server writes with "viser-user:".
const KEY_SESSION = "viser-user:voxeltrack.session";
const KEY_FRAME = "viser-user:voxeltrack.frame";
const KEY_SELECTED = "viser-user:voxeltrack.selected";
const KEY_TAB = "viser-user:voxeltrack.tab"; // names this tab to its scene, so the review panel moves only it

const state = {
  sessions: [],
  current: null, // name of the session shown
  detail: null, // its SessionDetail
  frame: 0,
  selected: null, // track id
  viewer: null, // GET /api/viewer
  events: null, // EventSource of the current run
  sceneFor: null, // session the iframe shows
  viewToken: 0, // drops stale view-strip responses
  pictures: new Map(), // url -> Promise of an HTMLImageElement
  version: 0, // bumped by every edit: the occlusion overlays' colours follow the ids
  highlight: [], // track ids the chosen review flag involves
  flags: [], // the review queue (GET .../review)
  flag: null, // id of the chosen flag
  tab: sessionStorage.getItem("voxeltrack.tab") || Math.random().toString(36).slice(2, 10),
};
sessionStorage.setItem("voxeltrack.tab", state.tab);

// --- the token ---------------------------------------------------------------------------------------------
// The server prints its URL as /?token=TOKEN (app/security.py). The page keeps the token in localStorage (so
// other tabs of this origin have it too), takes it out of the address bar, and sends it with every call:
// api() and upload() as an Authorization header; authed() adds it to the URLs the browser loads by itself
// (pictures, the progress stream, downloads), which cannot carry headers and are only ever GETs.
const KEY_TOKEN = "voxeltrack.token";
const TOKEN = (() => {
  const params = new URLSearchParams(location.search);
  const given = params.get("token");
  if (given) {
    localStorage.setItem(KEY_TOKEN, given);
    params.delete("token");
    const rest = params.toString();
    window.history.replaceState(null, "", location.pathname + (rest ? `?${rest}` : "") + location.hash);
  }
  return given || localStorage.getItem(KEY_TOKEN) || "";
})();

function authHeaders(headers = {}) {
  return { ...headers, Authorization: `Bearer ${TOKEN}` };
}

function authed(url) {
  return `${url}${url.includes("?") ? "&" : "?"}token=${encodeURIComponent(TOKEN)}`;
}

// --- helpers ---------------------------------------------------------------------------------------------

// Every call to the API goes through here (it attaches the token).
async function api(path, options = {}) {
  const response = await fetch(path, { ...options, headers: authHeaders(options.headers) });
  if (response.status === 401) {
    throw new Error("This page has no valid token: open the address the server printed (…/?token=…).");
  }
  const text = await response.text();
  const body = text ? JSON.parse(text) : null;
  if (!response.ok) throw new Error(body && body.detail ? body.detail : `${response.status} ${response.statusText}`);
  return body;
}

function say(text, bad = false) {
  const el = $("#status");
  el.textContent = text;
  el.style.color = bad ? "#ffb4a8" : "";
}

function message(el, text, bad = false) {
  el.textContent = text;
  el.classList.toggle("bad", bad);
}

function sessionUrl(path = "") {
  return `/api/sessions/${encodeURIComponent(state.current)}${path}`;
}

// --- sessions --------------------------------------------------------------------------------------------

async function loadSessions() {
  state.sessions = await api("/api/sessions");
  const list = $("#sessions");
  list.replaceChildren();
  for (const s of state.sessions) {
    const li = document.createElement("li");
    li.dataset.name = s.name;
    li.classList.toggle("current", s.name === state.current);
    const name = document.createElement("span");
    name.className = "name";
    name.textContent = s.name;
    const info = document.createElement("span");
    info.className = "state";
    info.textContent = s.error ? "broken" : `${s.cameras.length} cams, ${s.num_frames} frames · ${s.job ? s.job.state : (s.has_results ? "results" : "not run")}`;
    const del = document.createElement("button");
    del.className = "delete";
    del.title = `delete ${s.name}`;
    del.textContent = "×";
    del.addEventListener("click", (e) => { e.stopPropagation(); deleteSession(s.name); });
    li.append(name, info, del);
    li.addEventListener("click", () => openSession(s.name));
    list.append(li);
  }
}

async function deleteSession(name) {
  if (!confirm(`Delete session ${name} and its results?`)) return;
  try {
    await api(`/api/sessions/${encodeURIComponent(name)}`, { method: "DELETE" });
    if (state.current === name) closeSession();
    await loadSessions();
  } catch (e) { say(e.message, true); }
}

function upload(event) {
  event.preventDefault();
  const name = $("#upload-name").value.trim();
  const archive = $("#upload-archive").files[0];
  const folder = Array.from($("#upload-folder").files);
  const msg = $("#upload-message");
  if (!archive && folder.length === 0) return message(msg, "Choose an archive or a folder.", true);
  const xhr = new XMLHttpRequest();
  let body;
  if (archive) {
    xhr.open("POST", `/api/sessions?name=${encodeURIComponent(name)}`);
    xhr.setRequestHeader("Content-Type", archive.type || "application/octet-stream");
    xhr.setRequestHeader("Authorization", authHeaders().Authorization);
    body = archive;
  } else {
    xhr.open("POST", "/api/sessions");
    xhr.setRequestHeader("Authorization", authHeaders().Authorization);
    body = new FormData();
    body.append("name", name);
    for (const f of folder) body.append("files", f, f.webkitRelativePath || f.name);
  }
  const bar = $("#upload-progress");
  bar.hidden = false;
  bar.value = 0;
  xhr.upload.onprogress = (e) => { if (e.lengthComputable) bar.value = e.loaded / e.total; };
  xhr.onload = async () => {
    bar.hidden = true;
    let detail = "";
    try { detail = JSON.parse(xhr.responseText).detail || ""; } catch (_) { /* not JSON */ }
    if (xhr.status === 201) {
      message(msg, `Uploaded ${name}.`);
      $("#upload-form").reset();
      await loadSessions();
      openSession(name);
    } else {
      message(msg, detail || `upload failed (${xhr.status})`, true);
    }
  };
  xhr.onerror = () => { bar.hidden = true; message(msg, "upload failed: the connection broke", true); };
  message(msg, "Uploading…");
  xhr.send(body);
}

function closeSession() {
  state.current = null;
  state.detail = null;
  if (state.events) state.events.close();
  $("#run-panel").hidden = true;
  $("#tracks-panel").hidden = true;
  $("#review-panel").hidden = true;
  state.flags = [];
  state.flag = null;
  state.highlight = [];
  $("#scene").hidden = true;
  $("#scene").removeAttribute("src");
  state.sceneFor = null;
  $("#scene-placeholder").hidden = false;
  $("#views").replaceChildren();
}

async function openSession(name) {
  if (state.current !== name) {
    closeSession();
    state.current = name;
    state.frame = 0;
    state.selected = null;
  }
  try {
    state.detail = await api(sessionUrl());
  } catch (e) { return say(e.message, true); }
  await loadSessions();
  const d = state.detail;
  $("#run-panel").hidden = false;
  $("#run-session").textContent = name;
  if (d.error) say(d.error, true); else say(`${name}: ${d.cameras.length} cameras, ${d.num_frames} frames`);
  showJob(d.job);
  if (d.job && !TERMINAL.includes(d.job.state)) watchRun();
  if (d.has_results) await showResults();
}

// --- runs ------------------------------------------------------------------------------------------------

function showJob(job) {
  const text = !job ? (state.detail && state.detail.has_results ? "results ready" : "not run yet")
    : job.state === "running" ? `running: ${job.stage} ${job.done}/${job.total}`
    : job.state === "failed" ? `failed: ${job.error}`
    : job.state === "interrupted" ? `interrupted (${job.error}); run it again`
    : job.state;
  $("#run-state").textContent = text;
  $("#run-state").classList.toggle("bad", !!job && job.state === "failed");
  $("#run-progress").value = job && job.total ? job.done / job.total : (job && job.state === "done" ? 1 : 0);
  // What the run warned of (a rig that looks miscalibrated, someone beyond the space's wall): the same lines
  // `voxeltrack run` prints.
  const warnings = $("#run-warnings");
  warnings.replaceChildren(...(job && job.warnings ? job.warnings : []).map((w) => {
    const li = document.createElement("li");
    li.textContent = `warning: ${w}`;
    return li;
  }));
  const active = !!job && !TERMINAL.includes(job.state);
  $("#run-start").disabled = active;
  $("#run-cancel").disabled = !active;
}

function watchRun() {
  if (state.events) state.events.close();
  const name = state.current;
  const source = new EventSource(authed(sessionUrl("/run/events")));
  state.events = source;
  source.addEventListener("progress", async (e) => {
    const job = JSON.parse(e.data);
    if (name !== state.current) return source.close();
    showJob(job);
    if (job && TERMINAL.includes(job.state)) {
      source.close();
      await openSession(name);
    }
  });
  source.onerror = () => source.close();
}

async function startRun() {
  try {
    showJob(await api(sessionUrl("/run"), { method: "POST" }));
    watchRun();
  } catch (e) { say(e.message, true); }
}

async function cancelRun() {
  try { showJob(await api(sessionUrl("/run/cancel"), { method: "POST" })); } catch (e) { say(e.message, true); }
}

// --- results: scene, tracks, history ---------------------------------------------------------------------

async function showResults() {
  $("#tracks-panel").hidden = false;
  $("#review-panel").hidden = false;
  setExportLinks();
  await Promise.all([showScene(), loadTracks(), loadHistory(), loadReview(), renderViews()]);
}

// The export links, with the smoothing cut-off where one is set (the tracks' exports only, not the review log).
function setExportLinks() {
  const hz = Number($("#export-smooth").value);
  for (const a of document.querySelectorAll("#exports a")) {
    const smooth = hz > 0 && a.dataset.export !== "review.json" ? `?smooth=${hz}` : "";
    a.href = authed(sessionUrl(`/exports/${a.dataset.export}${smooth}`));
  }
}

async function showScene() {
  if (!state.viewer) state.viewer = await api("/api/viewer");
  if (!state.viewer.available) {
    $("#scene-placeholder").textContent = "The 3D scene is not running on this server.";
    return;
  }
  if (state.sceneFor === state.current) return;
  state.sceneFor = state.current;
  localStorage.setItem(KEY_SESSION, state.current);
  localStorage.setItem(KEY_TAB, state.tab);
  const ws = encodeURIComponent(`ws://${location.hostname}:${state.viewer.port}/?token=${encodeURIComponent(TOKEN)}`);
  const iframe = $("#scene");
  iframe.src = `${state.viewer.client_url}?websocket=${ws}&session=${encodeURIComponent(state.current)}`;
  iframe.hidden = false;
  $("#scene-placeholder").hidden = true;
}

async function loadTracks() {
  const tracks = await api(sessionUrl("/tracks"));
  const body = $("#tracks tbody");
  body.replaceChildren();
  for (const t of tracks) {
    const tr = document.createElement("tr");
    tr.dataset.id = t.id;
    tr.classList.toggle("selected", t.id === state.selected);
    const cells = [`<span class="swatch" style="background:${t.color}"></span>`, t.id, t.num_frames,
      `${t.first_frame}–${t.last_frame}`, t.mean_score.toFixed(2)];
    for (const c of cells) {
      const td = document.createElement("td");
      td.innerHTML = String(c);
      tr.append(td);
    }
    tr.addEventListener("click", () => select(t.id));
    body.append(tr);
  }
}

function select(id, highlight = []) {
  state.selected = id;
  state.highlight = highlight;
  $("#selected-track").textContent = id === null ? "none" : `#${id}`;
  for (const tr of document.querySelectorAll("#tracks tbody tr")) tr.classList.toggle("selected", Number(tr.dataset.id) === id);
  renderViews();
}

async function loadHistory() {
  const h = await api(sessionUrl("/edits"));
  const list = $("#history");
  list.replaceChildren();
  for (const e of h.entries) {
    const li = document.createElement("li");
    li.textContent = e.description;
    li.classList.toggle("undone", e.undone);
    list.append(li);
  }
  $("#undo").disabled = !h.can_undo;
  $("#redo").disabled = !h.can_redo;
}

async function afterEdit() {
  state.version += 1;
  await Promise.all([loadTracks(), loadHistory(), loadReview(), renderViews()]);
}

async function edit(op) {
  const msg = $("#edit-message");
  const id = state.selected;
  if (id === null) return message(msg, "Select a track first (click its row or its skeleton).", true);
  const newId = Number($("#edit-new-id").value);
  const other = Number($("#edit-other-id").value);
  const body = {
    relabel: { op, track_id: id, new_id: newId },
    split: { op, track_id: id, at_frame: state.frame },
    delete: { op, track_id: id },
    swap: { op, id_a: id, id_b: other, from_frame: state.frame },
    merge: { op, keep_id: id, other_id: other },
  }[op];
  try {
    await api(sessionUrl("/edits"), { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
    message(msg, `Done: ${op}.`);
    if (op === "relabel") state.selected = newId;
    if (op === "delete") state.selected = null;
    select(state.selected);
    await afterEdit();
  } catch (e) { message(msg, e.message, true); }
}

async function historyStep(action) {
  try {
    await api(sessionUrl(`/edits/${action}`), { method: "POST" });
    await afterEdit();
  } catch (e) { message($("#edit-message"), e.message, true); }
}

// --- the review queue -----------------------------------------------------------------------------------

function describeFix(s) {
  if (!s) return "no automatic fix: look and fix by hand";
  if (s.op === "swap") return `swap #${s.id_a} and #${s.id_b} from frame ${s.from_frame}`;
  if (s.op === "merge") return `merge #${s.other_id} into #${s.keep_id}`;
  if (s.op === "split") return `split #${s.track_id} at frame ${s.at_frame} into a new track`;
  if (s.op === "delete") {
    const range = s.from_frame === undefined || s.from_frame === null ? "" : ` in frames ${s.from_frame}–${s.to_frame}`;
    return `delete #${s.track_id}${range}`;
  }
  return s.op;
}

function visibleFlags() {
  return $("#review-show-done").checked ? state.flags : state.flags.filter((f) => f.status === "open");
}

async function loadReview() {
  let body;
  try { body = await api(sessionUrl("/review")); } catch (e) { return message($("#review-message"), e.message, true); }
  state.flags = body.flags;
  const c = body.counts;
  $("#review-counts").textContent = `${c.open} open · ${c.applied} applied · ${c.dismissed} dismissed`;
  renderReview();
}

function renderReview() {
  const list = $("#review-list");
  list.replaceChildren();
  for (const f of visibleFlags()) {
    const li = document.createElement("li");
    li.dataset.id = f.id;
    li.className = f.status;
    li.classList.toggle("current", f.id === state.flag);
    const sev = document.createElement("span");
    sev.className = "sev";
    sev.title = `severity ${f.severity.toFixed(2)}`;
    const bar = document.createElement("span");
    bar.style.width = `${Math.round(100 * f.severity)}%`;
    sev.append(bar);
    const what = document.createElement("span");
    what.className = "what";
    const frames = f.first_frame === f.last_frame ? `frame ${f.first_frame}` : `frames ${f.first_frame}–${f.last_frame}`;
    what.textContent = `${f.kind} · ${frames} · ${f.tracks.map((t) => "#" + t).join(" ")}${f.status === "open" ? "" : ` (${f.status})`}`;
    const why = document.createElement("span");
    why.className = "why";
    why.textContent = f.reason;
    li.append(sev, what, why);
    li.addEventListener("click", () => chooseFlag(f.id));
    list.append(li);
  }
  const f = state.flags.find((x) => x.id === state.flag);
  $("#review-current").textContent = f ? `Fix: ${describeFix(f.suggestion)}` : "";
  $("#review-apply").disabled = !f || !f.suggestion || f.status !== "open";
  $("#review-dismiss").disabled = !f || f.status !== "open";
}

async function chooseFlag(id) {
  const f = state.flags.find((x) => x.id === id);
  if (!f) return;
  state.flag = id;
  select(f.tracks[0], f.tracks);
  setFrame(f.first_frame);
  renderReview();
  const li = $(`#review-list li[data-id="${CSS.escape(id)}"]`);
  if (li) li.scrollIntoView({ block: "nearest" });
  try {
    await api(sessionUrl("/review/focus"), {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ frame: f.first_frame, tracks: f.tracks, tab: state.tab }),
    });
  } catch (e) { message($("#review-message"), e.message, true); }
}

function stepFlag(delta) {
  const flags = visibleFlags();
  if (!flags.length) return;
  const at = flags.findIndex((f) => f.id === state.flag);
  const next = at < 0 ? (delta > 0 ? 0 : flags.length - 1) : Math.max(0, Math.min(flags.length - 1, at + delta));
  chooseFlag(flags[next].id);
}

async function actOnFlag(action) {
  const id = state.flag;
  const f = state.flags.find((x) => x.id === id);
  const msg = $("#review-message");
  if (!f) return message(msg, "Choose a flag first.", true);
  const position = visibleFlags().findIndex((x) => x.id === id);
  try {
    await api(sessionUrl(`/review/${encodeURIComponent(id)}/${action}`), { method: "POST" });
  } catch (e) { return message(msg, e.message, true); }
  message(msg, action === "apply" ? `Applied: ${describeFix(f.suggestion)} (undo takes it back).` : `Dismissed ${f.kind} flag.`);
  if (action === "apply") await afterEdit(); else await loadReview();
  const flags = visibleFlags();
  if (flags.length) chooseFlag(flags[Math.min(Math.max(position, 0), flags.length - 1)].id);
  else { state.flag = null; renderReview(); }
}

// --- the view strip --------------------------------------------------------------------------------------

function setFrame(frame) {
  if (!state.detail) return;
  const f = Math.max(0, Math.min(state.detail.num_frames - 1, frame | 0));
  if (f === state.frame && $("#frame").value === String(f)) return;
  state.frame = f;
  $("#frame").value = String(f);
  renderViews();
}

function picture(src) {
  if (state.pictures.has(src)) return state.pictures.get(src);
  const p = new Promise((resolve) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => resolve(null);
    img.src = authed(src);
  });
  state.pictures.set(src, p);
  if (state.pictures.size > 200) state.pictures.delete(state.pictures.keys().next().value);
  return p;
}

async function renderViews() {
  const d = state.detail;
  if (!d || !d.has_results) return;
  const token = ++state.viewToken;
  const frame = state.frame;
  let body;
  try { body = await api(sessionUrl(`/frames/${frame}?voxels=0`)); } catch (e) { return say(e.message, true); }
  const overlay = $("#show-overlay").checked;
  const cams = d.camera_params;
  const images = await Promise.all(cams.map((c) => Promise.all([
    d.has_images ? picture(sessionUrl(`/frames/${frame}/views/${encodeURIComponent(c.name)}/image.jpg?width=480`)) : null,
    overlay ? picture(sessionUrl(`/frames/${frame}/views/${encodeURIComponent(c.name)}/occlusion.png?v=${state.version}${state.selected === null ? "" : `&selected=${state.selected}`}`)) : null,
  ])));
  if (token !== state.viewToken) return; // a newer frame was asked for meanwhile
  $("#frame-info").textContent = `${body.people.length} people · ${body.peaks.length} root peaks`;
  const strip = $("#views");
  strip.replaceChildren();
  cams.forEach((cam, v) => {
    const [W, H] = cam.image_size;
    const wrap = document.createElement("div");
    wrap.className = "view";
    const canvas = document.createElement("canvas");
    const height = 176;
    const scale = height / H;
    canvas.width = Math.round(W * scale);
    canvas.height = height;
    canvas.dataset.camera = cam.name;
    const g = canvas.getContext("2d");
    const [pic, mask] = images[v];
    if (pic) g.drawImage(pic, 0, 0, canvas.width, canvas.height);
    if (mask) { g.imageSmoothingEnabled = false; g.drawImage(mask, 0, 0, canvas.width, canvas.height); }
    for (const person of body.people) drawPerson(g, person, person.views[v], scale);
    const caption = document.createElement("span");
    caption.className = "caption";
    caption.textContent = `cam ${cam.name}`;
    wrap.append(canvas, caption);
    strip.append(wrap);
  });
}

function drawPerson(g, person, view, scale) {
  const selected = person.id === state.selected || state.highlight.includes(person.id);
  const color = selected ? "rgb(255,221,0)" : person.color; // track colours come from the API
  const px = (q) => [(q[0] + 0.5) * scale - 0.5, (q[1] + 0.5) * scale - 0.5]; // pixel centres (camera.py)
  g.lineWidth = selected ? 3 : 2;
  g.strokeStyle = color;
  for (const [a, b] of BONES) {
    const qa = view.joints[a], qb = view.joints[b];
    if (!qa || !qb) continue;
    g.beginPath();
    g.moveTo(...px(qa));
    g.lineTo(...px(qb));
    g.stroke();
  }
  // Joints the track kept continuous this frame (held or snapped, voxeltrack/continuity.py; or a spike taken
  // out, voxeltrack/despike.py): hollow rings.
  g.lineWidth = 1.5;
  for (const j of person.continued || []) {
    const q = view.joints[j];
    if (!q) continue;
    g.beginPath();
    g.arc(...px(q), 4, 0, 2 * Math.PI);
    g.stroke();
  }
  if (view.box) {
    const [x0, y0] = px(view.box.slice(0, 2));
    const [x1, y1] = px(view.box.slice(2, 4));
    g.lineWidth = 1;
    g.setLineDash([4, 3]);
    g.strokeRect(x0, y0, x1 - x0, y1 - y0);
    g.setLineDash([]);
    g.fillStyle = color;
    g.font = "11px system-ui, sans-serif";
    const label = `${person.id < 0 ? "?" : "#" + person.id}${view.weight === null ? "" : " w " + view.weight.toFixed(2)}`;
    g.fillText(label, x0 + 2, Math.max(11, y0 - 3));
  }
}

// --- wiring ----------------------------------------------------------------------------------------------

// The 3D scene reports its frame and selection through localStorage (the edits are the page's own); a page
// sees other documents' writes (the iframe's) as storage events.
window.addEventListener("storage", (e) => {
  if (!state.current || e.newValue === null) return;
  if (e.key === KEY_FRAME) {
    const at = e.newValue.lastIndexOf(":");
    if (e.newValue.slice(0, at) === state.current) setFrame(Number(e.newValue.slice(at + 1)));
  } else if (e.key === KEY_SELECTED) {
    const id = e.newValue === "" ? null : Number(e.newValue);
    if (id !== state.selected) select(id); // the scene echoing a review flag's choice keeps its highlight
  }
});

$("#upload-form").addEventListener("submit", upload);
$("#run-start").addEventListener("click", startRun);
$("#run-cancel").addEventListener("click", cancelRun);
$("#undo").addEventListener("click", () => historyStep("undo"));
$("#redo").addEventListener("click", () => historyStep("redo"));
$("#frame").addEventListener("change", (e) => setFrame(Number(e.target.value)));
$("#show-overlay").addEventListener("change", renderViews);
$("#review-show-done").addEventListener("change", renderReview);
$("#review-prev").addEventListener("click", () => stepFlag(-1));
$("#review-next").addEventListener("click", () => stepFlag(+1));
$("#review-apply").addEventListener("click", () => actOnFlag("apply"));
$("#review-dismiss").addEventListener("click", () => actOnFlag("dismiss"));
$("#export-smooth").addEventListener("input", () => { if (state.current) setExportLinks(); });
document.addEventListener("keydown", (e) => {
  if (!state.current || $("#review-panel").hidden || e.ctrlKey || e.metaKey || e.altKey) return;
  if (e.target.closest && e.target.closest("input, textarea, select")) return;
  const act = { n: () => stepFlag(+1), p: () => stepFlag(-1), a: () => actOnFlag("apply"), d: () => actOnFlag("dismiss") }[e.key];
  if (act) { e.preventDefault(); act(); }
});
for (const b of document.querySelectorAll("#edit-form button[data-op]")) b.addEventListener("click", () => edit(b.dataset.op));

loadSessions().then(() => {
  document.body.dataset.ready = "1";
  const wanted = new URLSearchParams(location.search).get("session");
  if (wanted) openSession(wanted);
}).catch((e) => say(e.message, true));
