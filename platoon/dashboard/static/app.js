// platoon dashboard page: frames from the server's WebSocket (/ws), drawn as a platoon strip,
// a vehicle table, four uPlot charts on one time axis, string-stability bars and an event log.
// Read-only: the only requests it makes are GET /api/state-like reads and, in a replay, the
// playback controls (/api/replay/...). Everything is served by the dashboard itself.
"use strict";

(function () {
  const PALETTE = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#46f0f0",
    "#f032e6", "#bcf60c", "#fabebe", "#008080", "#e6beff", "#9a6324", "#fffac8", "#800000",
    "#aaffc3", "#808000"];
  const WINDOW_S = 60;          // the charts' rolling window (simulated seconds)
  const MAX_POINTS = 1200;      // at most this many samples per chart (memory stays flat)
  const FRESH_BSM_MS = 200;     // a V2V link is drawn solid while its BSM is this fresh
  const KMH = 3.6;
  const ROOM_SHOWN_M = 0.5;     // a room over the policy's gap shown (a gap being opened)
  const colour = (id) => PALETTE[id % PALETTE.length];
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  const withToken = (path) => token ? path + (path.includes("?") ? "&" : "?") +
    "token=" + encodeURIComponent(token) : path;

  const state = {
    frames: 0, lastFrame: null, received: [], ids: [], epoch: null, lastT: null,
    buf: null, charts: {}, eventsSeen: 0, source: null, connected: false,
  };
  window.dashboard = state;  // for tests and benchmarks (frame counts, receive times)

  // -- connection ----------------------------------------------------------------------
  const conn = document.getElementById("conn");
  function setConn(cls, text) { conn.className = "conn " + cls; conn.textContent = text; }

  let retryMs = 500;
  function connect() {
    const proto = location.protocol === "https:" ? "wss://" : "ws://";
    const ws = new WebSocket(withToken(proto + location.host + "/ws"));
    ws.onopen = () => { retryMs = 500; state.connected = true; setConn("conn-ok", "connected"); };
    ws.onmessage = (ev) => {
      const received = Date.now();  // the wall clock (ms), as the server's and agents' stamps
      const frame = JSON.parse(ev.data);
      if (frame.type !== "frame") return;
      // [frame seq, server stamp (ns), page receive (ms), the agents' stamps (ns)]
      state.received.push([frame.seq, frame.stamp_ns, received, frame.agent_stamp_ns]);
      if (state.received.length > 5000) state.received.splice(0, 1000);
      onFrame(frame, received);
    };
    ws.onclose = () => {
      state.connected = false;
      setConn("conn-bad", "reconnecting");
      setTimeout(connect, retryMs);
      retryMs = Math.min(5000, retryMs * 2);
    };
    ws.onerror = () => ws.close();
  }

  // -- frames ---------------------------------------------------------------------------
  // Every frame's samples go into the charts' buffers; the drawing is done once per display
  // refresh with the newest frame, so a slow page skips frames instead of falling behind.
  let drawPending = false;
  function onFrame(f, receivedMs) {
    state.frames += 1;
    state.lastFrame = f;
    state.lastReceivedMs = receivedMs;
    if (f.source !== state.source) { state.source = f.source; setupReplay(f.source === "replay"); }
    const idsKey = f.id.join(",");
    if (idsKey !== state.ids.join(",") || f.epoch !== state.epoch) {
      state.ids = f.id.slice();
      state.epoch = f.epoch;
      resetCharts(f);
    }
    appendSample(f);
    if (!drawPending) {
      drawPending = true;
      requestAnimationFrame(draw);
    }
  }

  state.drawMs = [];  // how long each draw took (ms): the page's own share of the latency
  function draw() {
    drawPending = false;
    const t0 = performance.now();
    const f = state.lastFrame;
    drawHeader(f);
    drawStrip(f);
    drawFormation(f);
    drawTable(f);
    drawCharts();
    drawStability(f);
    drawEvents(f);
    if (f.source === "replay") drawReplay(f.status);
    state.drawMs.push(performance.now() - t0);
    if (state.drawMs.length > 5000) state.drawMs.splice(0, 1000);
  }

  const fmt = (x, d) => (x === null || x === undefined || !isFinite(x)) ? "–" : x.toFixed(d);

  function drawHeader(f) {
    const r = f.run;
    const el = document.getElementById("settings");
    if (r) {
      const parts = [
        ["scenario", r.scenario], ["controller", String(r.controller).toUpperCase()],
        ["h", r.headway_s + " s"], ["vehicles", r.vehicles],
        ["latency", r.latency_ms + " ms"], ["loss", r.loss], ["seed", r.seed],
        ["backend", r.backend],
      ];
      el.innerHTML = parts.map(([k, v]) => `${k} <b>${escapeHtml(String(v))}</b>`).join(" · ");
    }
    document.getElementById("simtime").textContent = "t = " + fmt(f.t_s, 1) + " s";
    if (state.connected) {
      const age = f.status && f.status.data_age_s;
      if (f.source === "live" && (age === null || age === undefined)) setConn("conn-wait", "no data yet");
      else if (f.source === "live" && age > 2) setConn("conn-wait", "no data for " + age.toFixed(0) + " s");
      else setConn("conn-ok", f.source === "replay" ? "replay" : "live");
    }
  }

  function escapeHtml(s) {
    return s.replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;",
      '"': "&quot;", "'": "&#39;" })[c]);
  }

  function badge(mode) {
    const m = String(mode || "");
    if (m === "cacc") return ["CACC", "cacc"];
    if (m === "acc" || m === "hold") return ["ACC", "acc"];
    if (m === "leader") return ["LEAD", "leader"];
    if (m === "dcacc" || m === "degraded") return ["dCACC", "degraded"];  // on the radar's estimate
    return ["fault", "fault"];  // safe-stop, fault, anything the page does not know
  }

  // Colour band of a follower: danger / close / ok, by its time gap and time to collision.
  function band(f, j) {
    const h = f.run ? f.run.headway_s : 0.6;
    const th = f.time_headway_s[j], ttc = f.ttc_s[j];
    if ((ttc !== null && ttc < 3) || (th !== null && th < 0.5 * h)) return "bad";
    if ((ttc !== null && ttc < 6) || (th !== null && th < 0.8 * h)) return "warn";
    return "ok";
  }
  const BAND = { ok: "#2e9e5b", warn: "#d8a321", bad: "#d6453d" };

  function drawStrip(f) {
    const svg = document.getElementById("strip");
    const n = f.id.length;
    if (!n) { svg.innerHTML = ""; return; }
    const xs = f.x_m.filter((x) => x !== null);
    const lo = Math.min(...xs) - 8, hi = Math.max(...xs) + 4;
    const W = 1000, scale = W / Math.max(hi - lo, 1);
    const X = (x) => (x - lo) * scale;
    const length = 4.87;
    let out = "";
    out += `<line x1="0" y1="70" x2="${W}" y2="70" stroke="#2a3540" stroke-dasharray="12 10"/>`;
    // In the platoon protocol a car in no platoon (a joiner, a leaver) is drawn below the
    // platoon's row, as in the next lane (the page knows no lanes: only the cars' word).
    const protocol = f.platoon.some((p) => p !== null);
    for (let j = 0; j < n; j++) {
      const x = f.x_m[j];
      if (x === null) continue;
      const id = f.id[j];
      const left = X(x - length), w = Math.max(length * scale, 6);
      const fill = f.index[j] === 0 ? "#556" : BAND[band(f, j)];
      const [label, cls] = badge(f.mode[j]);
      const free = protocol && f.platoon[j] === null;
      out += `<g class="veh${free ? " free" : ""}" data-id="${id}" opacity="${f.alive[j] ? 1 : 0.4}">`;
      if (free) {
        out += `<rect x="${left}" y="90" width="${w}" height="18" rx="4" fill="#334" stroke="${colour(id)}" stroke-width="3" stroke-dasharray="4 2"/>`;
        out += `<text x="${left + w / 2}" y="103" text-anchor="middle">${id}</text></g>`;
        continue;
      }
      out += `<rect x="${left}" y="38" width="${w}" height="22" rx="4" fill="${fill}" stroke="${colour(id)}" stroke-width="3"/>`;
      out += `<text x="${left + w / 2}" y="53" text-anchor="middle">${id}</text>`;
      out += `<text x="${left + w / 2}" y="82" text-anchor="middle" class="mode mode-${cls}">${label}</text>`;
      out += `</g>`;
      // The gap to the predecessor (the car it names, in the platoon protocol; else the one
      // ahead by index), and the V2V link drawn solid or dashed by BSM age.
      const named = f.predecessor[j] !== null || f.platoon[j] !== null;
      const p = named ? f.id.indexOf(f.predecessor[j]) : f.index.indexOf(f.index[j] - 1);
      if (p >= 0 && f.x_m[p] !== null) {
        const a = X(x), b = X(f.x_m[p] - length);
        const mid = (a + b) / 2;
        const age = f.bsm_age_ms[j];
        const dash = (age === null || age > FRESH_BSM_MS) ? ' stroke-dasharray="5 5"' : "";
        out += `<line class="link" data-id="${id}" x1="${a}" y1="30" x2="${b}" y2="30" stroke="#7fb0ff" stroke-width="2"${dash}/>`;
        const room = f.gap_extra_m[j];
        const opening = room !== null && room > ROOM_SHOWN_M ? ` · +${fmt(room, 1)} m` : "";
        out += `<text class="gaplabel${opening ? " opening" : ""}" data-id="${id}" x="${mid}" y="24" text-anchor="middle">${fmt(f.gap_m[j], 1)} m · ${fmt(f.time_headway_s[j], 2)} s${opening}</text>`;
      }
    }
    svg.innerHTML = out;
  }

  // The platoons as their cars say (platoon id, predecessor): each a chain from its head (no
  // predecessor in it) back; cars in none are listed as free.
  function formations(f) {
    const byPlatoon = new Map();
    for (let j = 0; j < f.id.length; j++) {
      const p = f.platoon[j];
      if (p === null) continue;
      if (!byPlatoon.has(p)) byPlatoon.set(p, []);
      byPlatoon.get(p).push(j);
    }
    const out = [];
    for (const [p, rows] of [...byPlatoon.entries()].sort((a, b) => a[0] - b[0])) {
      const ids = rows.map((j) => f.id[j]);
      const behind = new Map(rows.map((j) => [f.predecessor[j], f.id[j]]));
      let head = rows.find((j) => f.predecessor[j] === null || !ids.includes(f.predecessor[j]));
      const chain = [];
      let id = head === undefined ? ids[0] : f.id[head];
      while (id !== undefined && !chain.includes(id)) { chain.push(id); id = behind.get(id); }
      for (const other of ids) if (!chain.includes(other)) chain.push(other);
      out.push([p, chain]);
    }
    const free = f.id.filter((_, j) => f.platoon[j] === null);
    return [out, free];
  }
  state.formations = () => state.lastFrame ? formations(state.lastFrame) : null;

  function drawFormation(f) {
    const el = document.getElementById("formation");
    if (!f.platoon.some((p) => p !== null)) { el.innerHTML = ""; return; }  // a fixed platoon
    const [platoons, free] = formations(f);
    const car = (id) => `<span class="car" style="border-color:${colour(id)}">${id}</span>`;
    let html = platoons.map(([p, chain]) =>
      `<span class="platoon" data-platoon="${p}">platoon ${p}: ${chain.map(car).join("")}</span>`).join("");
    if (free.length) html += `<span class="free">no platoon: ${free.map(car).join("")}</span>`;
    el.innerHTML = html;
  }

  const TABLE = [
    ["v_mps", (v) => fmt(v === null ? null : v * KMH, 1)],
    ["a_mps2", (v) => fmt(v, 2)], ["a_des_mps2", (v) => fmt(v, 2)],
    ["gap_m", (v) => fmt(v, 2)], ["desired_gap_m", (v) => fmt(v, 2)],
    ["spacing_error_m", (v) => fmt(v, 2)], ["time_headway_s", (v) => fmt(v, 2)],
    ["ttc_s", (v) => fmt(v, 1)], ["bsm_age_ms", (v) => fmt(v, 0)],
    ["v2v_loss_ratio", (v) => v === null ? "–" : (100 * v).toFixed(1) + " %"],
    ["platoon", (v) => v === null ? "–" : String(v)],
    ["maneuver", (v) => v === null ? "–" : escapeHtml(String(v))],
    ["gap_extra_m", (v) => v === null || Math.abs(v) <= ROOM_SHOWN_M ? "–" : fmt(v, 1)],
  ];

  function drawTable(f) {
    const table = document.getElementById("vehicles");
    const body = table.tBodies[0];
    let html = "";
    for (let j = 0; j < f.id.length; j++) {
      const id = f.id[j];
      const [label, cls] = badge(f.mode[j]);
      html += `<tr data-id="${id}" class="${f.alive[j] ? "" : "gone"}">`;
      html += `<td><span class="swatch" style="background:${colour(id)}"></span>${id}</td>`;
      html += `<td class="mode"><span class="badge badge-${cls}">${label}</span></td>`;
      for (const [name, show] of TABLE) {
        const v = f[name][j];
        html += `<td data-field="${name}" data-value="${v === null ? "" : escapeHtml(String(v))}">${show(v)}</td>`;
      }
      html += "</tr>";
    }
    body.innerHTML = html;
    table.dataset.seq = String(f.seq);
  }

  // -- charts ---------------------------------------------------------------------------
  const CHARTS = [
    ["speed", "speed (km/h)", (f, j) => f.v_mps[j] === null ? null : f.v_mps[j] * KMH, true],
    ["error", "spacing error (m)", (f, j) => f.spacing_error_m[j], false],
    ["headway", "time headway (s)", (f, j) => f.time_headway_s[j], false],
  ];

  function resetCharts(f) {
    for (const c of Object.values(state.charts)) c.destroy();
    state.charts = {};
    state.lastT = null;
    const n = f.id.length;
    state.buf = { t: [], speed: [], error: [], headway: [], accel: [], ades: [] };
    for (let j = 0; j < n; j++) {
      for (const k of ["speed", "error", "headway", "accel", "ades"]) state.buf[k].push([]);
    }
    state.buf.ref = [];
    for (const [key, title, , withLeader] of CHARTS) {
      const series = [{}];
      for (let j = 0; j < n; j++) {
        series.push({ label: "veh " + f.id[j], stroke: colour(f.id[j]), width: 1.5,
          show: withLeader || f.index[j] !== 0, spanGaps: false });
      }
      if (key === "headway") series.push({ label: "h", stroke: "#fff", width: 1, dash: [6, 4] });
      state.charts[key] = makeChart("chart-" + key, title, series);
    }
    const series = [{}];
    for (let j = 0; j < n; j++) {
      series.push({ label: "a " + f.id[j], stroke: colour(f.id[j]), width: 1.5 });
    }
    for (let j = 0; j < n; j++) {
      series.push({ label: "a_des " + f.id[j], stroke: colour(f.id[j]), width: 1, dash: [4, 3],
        show: f.index[j] !== 0 });
    }
    state.charts.accel = makeChart("chart-accel", "acceleration (m/s²): actual, commanded dashed", series);
  }

  function makeChart(elId, title, series) {
    const el = document.getElementById(elId);
    el.innerHTML = "";
    const width = Math.max(300, el.clientWidth - 4);
    const opts = {
      title, width, height: 200, legend: { show: true, live: false },
      series: series.map((s, i) => i === 0 ? s : Object.assign({ points: { show: false } }, s)),
      scales: { x: { time: false } },
      axes: [
        { stroke: "#8a97a6", grid: { stroke: "#2a3540" }, label: "t (s)" },
        { stroke: "#8a97a6", grid: { stroke: "#2a3540" } },
      ],
      cursor: { sync: { key: "platoon" } },  // one shared time axis: the cursor moves on all four
    };
    const data = series.map(() => []);
    return new uPlot(opts, data, el);
  }

  function appendSample(f) {
    const b = state.buf;
    if (!b || f.t_s === null || f.t_s === state.lastT) return;
    state.lastT = f.t_s;
    b.t.push(f.t_s);
    const n = f.id.length;
    for (let j = 0; j < n; j++) {
      b.speed[j].push(CHARTS[0][2](f, j));
      b.error[j].push(f.spacing_error_m[j]);
      b.headway[j].push(f.time_headway_s[j]);
      b.accel[j].push(f.a_mps2[j]);
      b.ades[j].push(f.a_des_mps2[j]);
    }
    b.ref.push(f.run ? f.run.headway_s : null);
    // The rolling window: drop what is older than WINDOW_S or beyond MAX_POINTS.
    let drop = 0;
    while (drop < b.t.length && (b.t[b.t.length - 1] - b.t[drop] > WINDOW_S ||
      b.t.length - drop > MAX_POINTS)) drop++;
    if (drop) {
      b.t.splice(0, drop);
      b.ref.splice(0, drop);
      for (const k of ["speed", "error", "headway", "accel", "ades"]) {
        for (const arr of b[k]) arr.splice(0, drop);
      }
    }
  }

  function drawCharts() {
    const b = state.buf;
    if (!b || !state.charts.speed) return;
    state.charts.speed.setData([b.t, ...b.speed]);
    state.charts.error.setData([b.t, ...b.error]);
    state.charts.headway.setData([b.t, ...b.headway, b.ref]);
    state.charts.accel.setData([b.t, ...b.accel, ...b.ades]);
  }
  state.chartPoints = () => Object.fromEntries(
    Object.entries(state.charts).map(([k, c]) => [k, c.data[0].length]));

  // -- string stability ----------------------------------------------------------------
  function drawStability(f) {
    const svg = document.getElementById("stability");
    const followers = [];
    for (let j = 0; j < f.id.length; j++) if (f.index[j] > 0) followers.push(j);
    const W = 300, H = 140, top = 10, bottom = 20, max = 2.0;
    const Y = (r) => H - bottom - (Math.min(r, max) / max) * (H - top - bottom);
    const bw = (W - 30) / Math.max(followers.length, 1);
    let out = "";
    followers.forEach((j, i) => {
      const r = f.rms_accel_ratio[j];
      const x = 25 + i * bw;
      if (r !== null) {
        const fill = r <= 1.0 + 1e-3 ? "#2e9e5b" : "#d6453d";
        out += `<rect class="bar" data-id="${f.id[j]}" data-ratio="${r}" x="${x + 2}" y="${Y(r)}" width="${bw - 4}" height="${H - bottom - Y(r)}" fill="${fill}"/>`;
      }
      out += `<text x="${x + bw / 2}" y="${H - 6}" text-anchor="middle">${f.id[j]}</text>`;
    });
    out += `<line x1="20" x2="${W}" y1="${Y(1)}" y2="${Y(1)}" stroke="#fff" stroke-dasharray="4 3"/>`;
    out += `<text x="2" y="${Y(1) + 3}">1.0</text><text x="2" y="${Y(2) + 8}">2.0</text>`;
    svg.innerHTML = out;
  }

  // -- events ---------------------------------------------------------------------------
  function drawEvents(f) {
    const list = document.getElementById("events");
    const events = f.events || [];
    const newest = events.length ? events[events.length - 1].seq : 0;
    if (newest === state.eventsSeen && list.childElementCount === Math.min(events.length, 200)) return;
    if (newest < state.eventsSeen) list.innerHTML = "";  // the timeline went back (a seek)
    state.eventsSeen = newest;
    list.innerHTML = events.slice().reverse().map((e) =>
      `<li class="k-${escapeHtml(String(e.kind))}"><span class="t">${fmt(e.t_s, 2)} s</span>` +
      `veh ${escapeHtml(String(e.vehicle))} · <b>${escapeHtml(String(e.kind))}</b> ` +
      `${escapeHtml(String(e.detail || ""))}</li>`).join("");
  }

  // -- replay controls -----------------------------------------------------------------
  let sliding = false;
  function setupReplay(on) {
    const bar = document.getElementById("replay");
    bar.hidden = !on;
    if (!on || bar.dataset.ready) return;
    bar.dataset.ready = "1";
    const post = (path) => fetch(withToken(path), { method: "POST" });
    document.getElementById("play").onclick = () => {
      const s = state.lastFrame && state.lastFrame.status;
      post(s && s.playing ? "/api/replay/pause" : "/api/replay/play");
    };
    document.getElementById("speed").onchange = (e) => post("/api/replay/speed?x=" + e.target.value);
    const slider = document.getElementById("slider");
    slider.oninput = () => { sliding = true; };
    slider.onchange = () => { sliding = false; post("/api/replay/seek?t_s=" + slider.value); };
  }

  function drawReplay(s) {
    if (!s) return;
    document.getElementById("play").textContent = s.playing ? "pause" : "play";
    const slider = document.getElementById("slider");
    slider.min = s.t0_s; slider.max = s.t1_s;
    if (!sliding) slider.value = s.t_s;
    document.getElementById("replaytime").textContent =
      fmt(s.t_s, 1) + " / " + fmt(s.t1_s, 1) + " s  ×" + s.speed;
  }

  window.addEventListener("resize", () => {
    for (const [key, c] of Object.entries(state.charts)) {
      const el = document.getElementById("chart-" + key);
      c.setSize({ width: Math.max(300, el.clientWidth - 4), height: 200 });
    }
  });
  connect();
})();
