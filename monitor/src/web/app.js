// knowmesh monitor page: draws /api/map once per map, then keeps robots,
// edge colours and tables up to date from /events (server-sent events) and
// a slower /api/state poll as a fallback.
"use strict";
const SVG_NS = "http://www.w3.org/2000/svg";
let map = null;         // /api/map
let mapName = null;
let loadingMap = false;
let lastState = null;
const pos = {};         // node id -> [x, y] in SVG units

function el(tag, attrs, text) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  return e;
}

// Slowdown = the fleet's recent times driven (travel less held) over the distance heuristic.
// A scale with several steps, so that a slow zone stands out even when the
// whole floor runs slower than the heuristic.
const SCALE = [[1.3, "#2e9d44"], [2.0, "#a5c400"], [3.0, "#e69b00"], [4.5, "#d62728"], [Infinity, "#7b1fa2"]];
function colour(slowdown) {
  if (slowdown === null || slowdown === undefined) return "#bbb";
  for (const [upTo, c] of SCALE) if (slowdown < upTo) return c;
  return SCALE[SCALE.length - 1][1];
}

function fmt(x, d) { return (x === null || x === undefined) ? "-" : Number(x).toFixed(d); }

async function loadMap() {
  if (loadingMap) return;
  loadingMap = true;
  try {
    const r = await fetch("/api/map", { cache: "no-store" });
    if (r.ok) { map = await r.json(); mapName = map.name; drawMap(); }
  } catch (e) { /* the next state retries */ }
  loadingMap = false;
}

function drawMap() {
  const [x0, y0, x1, y1] = map.bounds;
  const pad = 1.0;
  const svg = document.getElementById("map");
  svg.setAttribute("viewBox", `${x0 - pad} ${-(y1 + pad)} ${x1 - x0 + 2 * pad} ${y1 - y0 + 2 * pad}`);
  svg.setAttribute("data-map", map.name);
  // y grows upwards on the floor, downwards in SVG.
  for (const n of map.nodes) pos[n.id] = [n.x, -n.y];
  const edges = document.getElementById("edges");
  const nodes = document.getElementById("nodes");
  edges.replaceChildren();
  nodes.replaceChildren();
  for (const e of map.edges) {
    const [ax, ay] = pos[e.origin], [bx, by] = pos[e.dest];
    const len = Math.hypot(bx - ax, by - ay) || 1;
    // Each direction is drawn slightly to its right, so both show.
    const ox = -(by - ay) / len * 0.12, oy = (bx - ax) / len * 0.12;
    const line = el("line", {
      class: "edge", "data-edge": `${e.origin}>${e.dest}`,
      x1: ax + ox, y1: ay + oy, x2: bx + ox, y2: by + oy,
      stroke: colour(null), "stroke-width": 0.14,
    });
    line.appendChild(el("title", {}, `${e.origin} → ${e.dest}: ${fmt(e.length, 1)} m, heuristic ${fmt(e.heuristic_s, 1)} s`));
    edges.appendChild(line);
  }
  for (const n of map.nodes) {
    const g = el("g", { class: `node ${n.kind}`, "data-id": n.id });
    const [x, y] = pos[n.id];
    g.appendChild(el("circle", { cx: x, cy: y, r: n.kind === "junction" ? 0.12 : 0.28 }));
    if (n.kind !== "junction") g.appendChild(el("text", { x: x + 0.32, y: y - 0.25 }, n.id));
    g.appendChild(el("title", {}, n.id));
    nodes.appendChild(g);
  }
}

function render(state) {
  lastState = state;
  if (state.map && state.map !== mapName) loadMap().then(() => drawDynamic(lastState));
  drawDynamic(state);
}

function drawDynamic(state) {
  if (!state) return;
  const s = state.summary;
  document.getElementById("status-line").textContent =
    `${state.map || "map unknown"} · ${s.agents_alive} alive, ${s.agents_stale} stale, ${s.agents_left} left · ` +
    `${fmt(s.obs_per_s, 1)} obs/s · ${s.observations} observations`;
  // Edges, coloured by the fleet's recent travel times over the heuristic.
  const byEdge = {};
  for (const e of state.edges) byEdge[`${e.origin}>${e.dest}`] = e;
  // Closed edges (by an operator, or learned by the robots) are drawn dashed.
  const closed = {};
  for (const c of state.closed || []) closed[`${c.origin}>${c.dest}`] = c;
  for (const line of document.querySelectorAll("#edges .edge")) {
    const key = line.getAttribute("data-edge");
    const e = byEdge[key];
    if (closed[key]) {
      line.setAttribute("stroke", "#d00");
      line.setAttribute("stroke-width", 0.25);
      line.setAttribute("stroke-dasharray", "0.3 0.2");
      line.classList.add("closed");
      continue;
    }
    line.classList.remove("closed");
    line.removeAttribute("stroke-dasharray");
    line.setAttribute("stroke", colour(e ? e.slowdown : null));
    line.setAttribute("stroke-width", e && e.slowdown != null ? 0.2 : 0.12);
  }
  // Robots.
  const robots = document.getElementById("robots");
  const seen = new Set();
  for (const a of state.agents) {
    if (a.x === null || a.x === undefined || !map) continue;
    seen.add(a.id);
    let g = robots.querySelector(`g.robot[data-id="${CSS.escape(a.id)}"]`);
    if (!g) {
      g = el("g", { class: "robot", "data-id": a.id });
      g.appendChild(el("circle", { r: 0.35 }));
      g.appendChild(el("text", { x: 0.38, y: 0.78 }, a.id));
      g.appendChild(el("title", {}, a.id));
      robots.appendChild(g);
    }
    g.setAttribute("data-state", a.state);
    g.setAttribute("transform", `translate(${a.x} ${-a.y})`);
  }
  for (const g of Array.from(robots.children)) if (!seen.has(g.getAttribute("data-id"))) g.remove();
  // Tables. The ETA: planned seconds, and the p10-p90 interval apart (a
  // narrow table wraps it onto a line of its own).
  const eta = (st) => st.path_estimated_s == null ? ["-", null]
    : [`${Math.round(st.path_estimated_s)} s`,
       st.path_eta_p10_s == null ? null : `(${Math.round(st.path_eta_p10_s)}–${Math.round(st.path_eta_p90_s)})`];
  const tbody = document.querySelector("#agents tbody");
  tbody.replaceChildren();
  for (const a of state.agents) {
    const st = a.status || {};
    const p = st.position;
    // A zero-width space after the arrow: where a narrow table may wrap it.
    const at = !p ? "-" : p.kind === "node" ? p.node : `${p.origin}→\u200b${p.dest}`;
    // A clock off its peers' shows beside the agent's state.
    const row = [a.id, a.clock ? `${a.state} · ${a.clock}` : a.state, at, st.task || "-", st.tasks_total ? `${st.tasks_done}/${st.tasks_total}` : "-",
                 st.battery_soc == null ? "-" : `${Math.round(st.battery_soc * 100)}%`,
                 a.link || "-", eta(st)];
    const tr = document.createElement("tr");
    tr.className = "agent";
    tr.setAttribute("data-id", a.id);
    row.forEach((v, i) => {
      const td = document.createElement("td");
      if (Array.isArray(v)) {
        td.textContent = v[0];
        if (v[1]) {
          const span = document.createElement("span");
          span.className = "interval";
          span.textContent = v[1];
          td.append(" ", span);
        }
      } else {
        td.textContent = v;
      }
      if (i === 1) td.className = `state-${a.state}`;
      // The robot link's line (knowmesh nav2), coloured by its state.
      if (i === 6 && a.link && st.robot_link) td.className = `link link-${st.robot_link.state}`;
      tr.appendChild(td);
    });
    tbody.appendChild(tr);
  }
  const dl = document.getElementById("summary");
  dl.replaceChildren();
  const kv = [["observations", `${s.observations} on ${s.edges_observed} edges`], ["obs / s", fmt(s.obs_per_s, 2)],
              ["made / recv / fetched", `${s.made} / ${s.received} / ${s.fetched}`],
              ["fetch queries", `${s.fetches} (${fmt(s.fetches_per_s, 2)}/s)`], ["queries served", s.queries_served],
              ["rejected", `${s.rejected} by agents, ${s.monitor_rejected} by monitor`]];
  if (state.map_error) kv.push(["map", state.map_error]);
  for (const c of state.closed || []) {
    kv.push(["closed", `${c.origin}→\u200b${c.dest} by ${c.by}${c.issuer === "robot" ? " (learned)" : ""}` +
             (c.why ? ` (${c.why})` : "")]);
  }
  for (const [k, v] of kv) {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = v;
    dl.append(dt, dd);
  }
  const slow = state.edges.filter(e => e.slowdown != null).sort((a, b) => b.slowdown - a.slowdown).slice(0, 10);
  const sb = document.querySelector("#slow tbody");
  sb.replaceChildren();
  for (const e of slow) {
    const tr = document.createElement("tr");
    for (const v of [`${e.origin}→\u200b${e.dest}`, e.total, fmt(e.recent_mean_s, 1), fmt(e.heuristic_s, 1), `×${fmt(e.slowdown, 2)}`]) {
      const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
    }
    tr.style.color = colour(e.slowdown);
    sb.appendChild(tr);
  }
}

async function poll() {
  try {
    const r = await fetch("/api/state", { cache: "no-store" });
    if (r.ok) render(await r.json());
  } catch (e) {
    document.getElementById("status-line").textContent = "monitor unreachable";
  }
}

poll();
if (window.EventSource) {
  // /events sends one state and ends; EventSource reconnects after its retry hint.
  const es = new EventSource("/events");
  es.addEventListener("state", ev => { try { render(JSON.parse(ev.data)); } catch (e) { } });
}
setInterval(poll, 2000);
