// The operator's dashboard: renders what /api/stream pushes; commands are POSTs with the CSRF token.
// Its credential stays in memory and goes in a header with every request (the stream too): no
// cookie another page of this host sets can take it away; the cookie only lets a reload in.
"use strict";
const meta = (name) => document.querySelector(`meta[name="${name}"]`).content;
let csrf = meta("csrf"), role = meta("role"), credential = meta("credential");
const $ = (id) => document.getElementById(id);
let about = {}, trace = [];
const STALE_S = 6;            // the stream says something at least every 2 s while the data is true
const COMMAND_TIMEOUT_MS = 5000;
let lastSeen = 0, retryMs = 1000, source = null, live = false;

function el(tag, text, cls) {
  const e = document.createElement(tag);
  if (text !== undefined && text !== null) e.textContent = String(text);
  if (cls) e.className = cls;
  return e;
}
const fmt = (x, d = 2) => (x === null || x === undefined || Number.isNaN(x)) ? "–" : Number(x).toFixed(d);

function bars(values, scale, cls, dominantOf) {
  const box = document.createDocumentFragment();
  for (const [name, v] of Object.entries(values || {})) {
    const row = el("div", null, "row" + (dominantOf && dominantOf(name) ? " dominant" : ""));
    row.dataset.name = name;
    row.append(el("span", name, "name"));
    const bar = el("div", null, "bar " + cls), fill = el("div");
    fill.style.width = Math.max(0, Math.min(100, 100 * v / (scale(name) || 1))) + "%";
    bar.append(fill); row.append(bar, el("span", fmt(v, 1), "num"));
    box.append(row);
  }
  return box;
}

function table(id, head, rows) {
  const t = $(id); t.replaceChildren();
  if (head) { const tr = el("tr"); head.forEach((h, i) => tr.append(el("th", h, i ? "num" : ""))); t.append(tr); }
  for (const r of rows) { const tr = el("tr"); r.forEach((c, i) => tr.append(el("td", c, i ? "num" : ""))); t.append(tr); }
}

function drawTrace(secure) {
  const svg = $("wb"); svg.replaceChildren();
  const ns = "http://www.w3.org/2000/svg";
  if (!trace.length) return;
  const t1 = trace[trace.length - 1][0], t0 = t1 - 3600;
  const hi = Math.max(about.ideal || 20, ...trace.map((p) => p[1])), lo = Math.min(0, ...trace.map((p) => p[1]));
  const x = (t) => 300 * (t - t0) / 3600, y = (v) => 115 - 110 * (v - lo) / ((hi - lo) || 1);
  const line = document.createElementNS(ns, "line");
  Object.entries({x1: 0, x2: 300, y1: y(secure), y2: y(secure), stroke: "#b26a00", "stroke-dasharray": "4 3", "stroke-width": 1})
    .forEach(([k, v]) => line.setAttribute(k, v));
  const path = document.createElementNS(ns, "polyline");
  path.setAttribute("points", trace.map((p) => `${x(p[0]).toFixed(1)},${y(p[1]).toFixed(1)}`).join(" "));
  Object.entries({fill: "none", stroke: "#4a6fd8", "stroke-width": 1.5, "vector-effect": "non-scaling-stroke"})
    .forEach(([k, v]) => path.setAttribute(k, v));
  const label = (text, yy) => {
    const t = document.createElementNS(ns, "text");
    Object.entries({x: 3, y: yy, "font-size": 9, fill: "#6b6b70"}).forEach(([k, v]) => t.setAttribute(k, v));
    t.textContent = text; return t;
  };
  svg.append(line, path, label(`secure ${fmt(secure, 0)}`, y(secure) - 2), label(fmt(hi, 0), 10),
             label("−1 h", 117));
}

function render(st) {
  if (!st) return;
  const badge = $("state");
  badge.textContent = st.state + (st.paused && st.state !== "paused" ? " (pause asked)" : "");
  badge.className = "badge" + (st.estop ? " estop" : st.state === "running" ? "" : " hold");
  $("estop-banner").hidden = !st.estop;
  const since = st.estop_since;
  $("estop-since").textContent = st.estop && since ?
    ` Latched since robot time ${fmt((since.robot_s || 0) / 3600, 3)} h by ${since.by}` +
    (since.durable === false ? " — NOT on disk: a restart would not hold it." : "; a restart keeps it.") : "";
  const dominantMotivation = st.dominant;
  $("drives").replaceChildren(
    el("div", "drives", "muted"),
    bars(st.drives, (d) => (about.saturation || {})[d] || 100, "",
         (d) => (st.drive_motivation || {})[d] === dominantMotivation),
    el("div", "motivations", "muted"),
    bars(st.motivations, () => Math.max(40, ...Object.values(st.motivations || {})), "mot",
         (m) => m === dominantMotivation));
  $("wb-now").textContent = `Wb ${fmt(st.wellbeing)} (${st.wellbeing >= st.secure ? "secure" : "below secure"} ` +
    `at ${fmt(st.secure, 1)}), ${st.phase}, ${st.updates} updates, robot time ${fmt((st.robot_s || 0) / 3600, 3)} h`;
  drawTrace(st.secure);
  const sk = st.skill;
  $("skill").textContent = sk ? `${sk.action} — ${sk.state}` : "no skill running";
  $("skill-progress").style.width = (sk && sk.progress !== null ? 100 * sk.progress : 0) + "%";
  $("skill-note").textContent = sk && sk.note ? sk.note : "";
  table("objects", null, Object.entries(st.states || {}));
  const surprises = st.unexpected || [];
  $("surprises-note").hidden = !surprises.length;
  table("surprises", surprises.length ? ["object", "from", "to", "during", "times"] : null,
    surprises.map((u) => [u.object, u.from, u.to, u.during, u.count]));
  const bus = st.bus ? [["bus", `${st.bus.state}${st.bus.reopens ? `, reopened ${st.bus.reopens}×` : ""}`]] : [];
  table("boards", null, [...Object.entries(st.boards || {}), ...bus]);
  $("problem").textContent = st.problem || "";
  const model = st.model;
  if (model) {
    const p = model.plan;
    $("plan").textContent = (p ? (p.loaded_from ? `plan loaded from ${p.loaded_from} at update ${p.at}`
                                  : `plan ${p.version}, swapped in at update ${p.at} (made from ${p.made_from} skills)`)
                               : "no plan yet") + (model.planning ? "; a new plan is being made" : "")
                              + (model.problem ? `; ${model.problem}` : "");
    table("estimates", ["number", "unit", "prior", "estimate", "95 % interval", "n"],
      (model.estimates || []).map((e) => [e.key, e.unit, fmt(e.prior, 3), fmt(e.value, 3),
        e.ci95 ? `${fmt(e.ci95[0], 3)} .. ${fmt(e.ci95[1], 3)}` : "", e.count || 0]));
  } else {
    $("plan").textContent = `policy ${about.policy || "?"}: it learns its Q-tables, it has no model`;
  }
}

function alertOperator(text) {
  $("alert-text").textContent = text;
  $("alert").hidden = false;
}

async function command(btn) {
  const body = btn.dataset.phase ? {phase: btn.dataset.phase} : {};
  const what = btn.textContent;
  $("said").textContent = `${what}…`;
  const abort = new AbortController();
  const timer = setTimeout(() => abort.abort(), COMMAND_TIMEOUT_MS);
  let why = null;
  try {
    const r = await fetch(`/api/${btn.dataset.cmd}`, {method: "POST", credentials: "same-origin", signal: abort.signal,
      headers: {"Content-Type": "application/json", "X-CSRF-Token": csrf, Authorization: `Bearer ${credential}`},
      body: JSON.stringify(body)});
    const reply = await r.json().catch(() => ({ok: false, error: `HTTP ${r.status}`}));
    if (!reply.ok) why = reply.error || `HTTP ${r.status}`;
  } catch (e) {
    why = e.name === "AbortError" ? `no answer in ${COMMAND_TIMEOUT_MS / 1000} s` : "the robot cannot be reached";
  } finally {
    clearTimeout(timer);
  }
  if (why === null) {
    $("said").textContent = `${btn.dataset.cmd}: done`;
    if ($("alert").dataset.cmd === btn.dataset.cmd) $("alert").hidden = true;
  } else {
    $("said").textContent = "";
    $("alert").dataset.cmd = btn.dataset.cmd;
    alertOperator(`${what} FAILED: ${why}`);
  }
}

function setLive(yes) {
  live = yes;
  if (yes) lastSeen = Date.now();
}

function showFreshness() {
  const age = lastSeen ? Math.round((Date.now() - lastSeen) / 1000) : null;
  const stale = !live || age === null || age > STALE_S;
  document.body.classList.toggle("stale", stale && lastSeen > 0);
  const c = $("connection");
  c.hidden = !stale;
  if (stale) {
    c.textContent = (live ? "no news from the robot" : "connection lost, retrying") +
      (lastSeen ? ` — what is shown is ${age} s old` : "");
    $("state").className = "badge lost";
  }
}

function onMessage(m) {
  setLive(true);
  if (m.about) {
    about = m.about; trace = m.trace || [];
    $("title").textContent = `Maggie — ${about.scenario}, ${about.policy}`;
    $("footer").textContent = `signed in as ${m.role}` + (m.role === "viewer" ? " (watching only)" : "");
  } else {
    trace.push(...(m.trace || []));
    const end = trace.length ? trace[trace.length - 1][0] : 0;
    while (trace.length && trace[0][0] < end - 3600) trace.shift();
  }
  render(m.status);
  showFreshness();
}

function onBlock(block) {        // one server-sent event; a comment (":") is no news
  let event = "message";
  const data = [];
  for (const line of block.split("\n")) {
    if (line.startsWith("event:")) event = line.slice(6).trim();
    else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
  }
  if (event === "alive") setLive(true);
  else if (data.length) onMessage(JSON.parse(data.join("\n")));
}

async function connect() {       // the stream, read with fetch: its credential in a header
  try {
    const r = await fetch("/api/stream", {headers: {Authorization: `Bearer ${credential}`}, cache: "no-store"});
    if (r.ok) {
      retryMs = 1000;
      const reader = r.body.getReader(), decoder = new TextDecoder();
      let buffer = "";
      for (;;) {
        const {value, done} = await reader.read();
        if (done) break;
        buffer += decoder.decode(value, {stream: true});
        let cut;
        while ((cut = buffer.indexOf("\n\n")) >= 0) {
          onBlock(buffer.slice(0, cut));
          buffer = buffer.slice(cut + 2);
        }
      }
    }
  } catch (e) { /* the robot cannot be reached: said as "connection lost" */ }
  live = false;
  showFreshness();
  setTimeout(connect, retryMs);  // refused (a 503), ended, unreachable: again, later and later
  retryMs = Math.min(2 * retryMs, 30000);
}

async function signIn() {        // the token of the address's fragment, which no server ever sees
  const given = /(?:^#|&)token=([A-Za-z0-9_-]+)/.exec(location.hash);
  if (location.hash) history.replaceState(null, "", location.pathname);   // it leaves the address bar
  if (!credential && given) {
    const r = await fetch("/api/session", {method: "POST", credentials: "same-origin",
                                           headers: {Authorization: `Bearer ${given[1]}`}}).catch(() => null);
    if (r && r.ok) {
      const session = await r.json();
      credential = given[1]; role = session.role; csrf = session.csrf;
    }
  }
  return Boolean(credential);
}

signIn().then((signedIn) => {
  if (!signedIn) {
    $("signin").hidden = false;
    $("state").textContent = "not signed in";
    return;
  }
  document.querySelectorAll("#controls button, #estop").forEach((b) => {
    if (role !== "operator") b.disabled = true;
    b.addEventListener("click", () => command(b));
  });
  $("alert-close").addEventListener("click", () => { $("alert").hidden = true; });
  setInterval(showFreshness, 1000);
  connect();
});
