// The hasel-shoulder operator console (docs/WEB.md). One WebSocket to shoulder-web carries
// everything: the tick feed (every tick, in batches), events, and the calls, each with this tab's
// token. The heartbeats come from this tab: when it goes away, shoulderd's dead-man ramps down.
'use strict';

const WINDOW_S = 10;             // seconds of rig time in the live plots
const COLORS = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728'];
const CHANNELS = ['phi1', 'phi2', 'theta1', 'theta2'];

// Everything the page knows, in one place (the browser tests read it).
const S = {
  ws: null, authed: false, token: '', clientName: 'web console',
  info: null, leaseId: '', deadmanS: 0.5, heartbeat: false, heartbeats: 0,
  state: 'unknown', fault: 'none', holder: '',
  seq: -1, gaps: 0, ticks: 0, batches: 0,
  frames: 0, fps: 0, dirty: false,
  nextId: 1, pending: new Map(),
  run: null,                      // {id, status, rmse_mm, ...} of this tab's newest run
  teleop: false, padTarget: null, padDown: false, teleopSent: 0, teleopFeedback: null,
  estopClickedAt: 0, estopReplyMs: null, estopZeroMs: null,
  events: [],
  latencyMs: [],
  lastTickAt: 0, stale: true,
};
window.hasel = S;

const $ = (id) => document.getElementById(id);
function show(el, text, error) { const e = $(el); e.textContent = text; e.classList.toggle('error', !!error); }

// ---- the WebSocket --------------------------------------------------------------------------
function connect(again = false) {
  if (S.ws) { const old = S.ws; S.ws = null; old.close(); }
  if (!again) {
    S.reconnecting = false;
    S.token = $('token').value;
    S.clientName = $('client-name').value || 'web console';
  }
  const ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws');
  S.ws = ws;
  ws.onopen = () => ws.send(JSON.stringify({ type: 'hello', token: S.token }));
  ws.onmessage = (m) => handle(JSON.parse(m.data));
  ws.onclose = (e) => {
    if (S.ws !== ws) return;
    const wasAuthed = S.authed;
    S.authed = false;
    setLink(false, 'the console\'s connection closed' + (e.reason ? ': ' + e.reason : '') +
      (wasAuthed ? '; reconnecting' : ''));
    for (const p of S.pending.values()) p.reject(new Error('UNAVAILABLE: the console\'s connection closed'));
    S.pending.clear();
    // The gateway restarted or the network blinked: reconnect with the same token, once a second.
    // The lease is kept only if the heartbeats resume within shoulderd's dead-man period; if not,
    // the next heartbeat says "lease lost".
    if (S.teleop) { S.teleop = false; show('teleop-status', 'ended: the console\'s connection closed', true); drawPad(); }
    if (wasAuthed || S.reconnecting) { S.reconnecting = true; setTimeout(() => { if (!S.authed) connect(true); }, 1000); }
  };
}

function send(obj) {
  if (!S.ws || S.ws.readyState !== WebSocket.OPEN) throw new Error('UNAVAILABLE: not connected');
  S.ws.send(JSON.stringify(obj));
}

// A unary call on shoulderd; resolves with its response, rejects with "CODE: message".
function call(method, request = {}, type = 'call', onProgress = null) {
  const id = S.nextId++;
  return new Promise((resolve, reject) => {
    S.pending.set(id, { resolve, reject, onProgress });
    try { send({ type, id, method, request }); } catch (e) { S.pending.delete(id); reject(e); }
  });
}

function handle(m) {
  switch (m.type) {
    case 'welcome':
      S.authed = true; S.info = m.info; S.reconnecting = false;
      show('login-msg', 'connected as ' + m.info.caller_role.replace('ROLE_', '').toLowerCase());
      setLink(true, 'streaming');
      updateInfo(m.info);
      refreshRuns();
      break;
    case 'refused':
      S.authed = false; S.reconnecting = false;
      show('login-msg', m.message, true);
      setLink(false, 'refused');
      break;
    case 'reply': {
      const p = S.pending.get(m.id);
      if (!p) { if (!m.ok) show('msg', m.code + ': ' + m.message, true); break; }
      S.pending.delete(m.id);
      if (m.ok) p.resolve(m.response); else p.reject(new Error(m.code + ': ' + m.message));
      break;
    }
    case 'progress': { const p = S.pending.get(m.id); if (p && p.onProgress) p.onProgress(m.progress); break; }
    case 'ticks': onTicks(m); break;
    case 'event': onEvent(m.event); break;
    case 'events_reset': S.events = []; $('events').textContent = ''; break;
    case 'link': setLink(m.connected, m.message); break;
    case 'teleop_feedback': onTeleopFeedback(m.feedback); break;
    case 'teleop_end':
      S.teleop = false;
      show('teleop-status', 'ended: ' + m.code + (m.message ? ' (' + m.message + ')' : ''), m.code !== 'OK');
      drawPad();
      break;
  }
}

function setLink(up, why) {
  if (!up && S.teleop) show('teleop-status', 'unknown: the console lost its link to shoulderd (' + why + ')', true);
  if (up && S.linkDown) { S.linkDown = false; if (S.authed) { refreshInfo(); refreshRuns(); } }
  if (!up) S.linkDown = true;
  const e = $('link');
  e.textContent = up ? 'shoulderd: ' + why : why;
  e.className = 'badge ' + (up ? 'on' : 'off');
}

// ---- the feed and the plots ----------------------------------------------------------------
const cols = { t: [], rx: [], ry: [], ex: [], ey: [], mx: [], my: [], kv: [[], [], [], []], sv: [[], [], [], []] };
let plots = null;

function makePlots() {
  const width = Math.max(400, $('plots').clientWidth - 10);
  const axes = [{}, { size: 60 }];
  const mk = (el, series) => new uPlot({ width, height: 170, series: [{}, ...series], axes, legend: { live: false },
    scales: { x: { time: false } }, cursor: { show: false } }, [[], ...series.map(() => [])], $(el));
  plots = {
    pos: mk('plot-pos', [
      { label: 'ref x', stroke: '#000', width: 1.5 }, { label: 'ref y', stroke: '#777', width: 1.5 },
      { label: 'est x', stroke: COLORS[0] }, { label: 'est y', stroke: '#8cc4f0' },
      { label: 'mocap x', stroke: COLORS[3], dash: [4, 3] }, { label: 'mocap y', stroke: '#f0a0a0', dash: [4, 3] }]),
    kv: mk('plot-kv', CHANNELS.map((c, i) => ({ label: c, stroke: COLORS[i] }))),
    sense: mk('plot-sense', CHANNELS.map((c, i) => ({ label: c, stroke: COLORS[i] }))),
  };
}

function onTicks(b) {
  const n = b.sequence.length;
  if (!n) return;
  // Every tick shoulderd published is in some batch: a jump in the sequence is a tick this page
  // never got (a batch dropped for a slow tab, or shoulderd's own per-client drop).
  let prev = S.seq;
  for (let i = 0; i < n; i++) {
    const q = b.sequence[i];
    if (prev >= 0 && q > prev + 1) S.gaps += q - prev - 1;
    prev = q;
  }
  S.seq = prev; S.ticks += n; S.batches++; S.lastTickAt = performance.now();
  // The newest tick's age when this page got it: shoulderd published it, the gateway encoded it
  // (same host, docs/WEB.md "Figures"). Kept for the benchmark; the plots do not need it.
  const published = b.published_steady_ns[n - 1];  // the newest tick's
  if (b.encoded_unix_ns && published) {
    const ageAtEncodeMs = (b.encoded_steady_ns - published) / 1e6;
    S.latencyMs.push(ageAtEncodeMs + (performance.timeOrigin + performance.now()) - b.encoded_unix_ns / 1e6);
    if (S.latencyMs.length > 20000) S.latencyMs.splice(0, 10000);
  }
  // docs/DATA.md's columns, as state.csv names them: commanded_phi1_kV, sensing_phi1_V, ...
  const kV = CHANNELS.map((ch) => b[`commanded_${ch}_kV`]);
  const sV = CHANNELS.map((ch) => b[`sensing_${ch}_V`]);
  for (let i = 0; i < n; i++) {
    cols.t.push(b.t_s[i]);
    cols.rx.push(b.reference_x_mm[i]); cols.ry.push(b.reference_y_mm[i]);
    const ev = b.estimate_valid[i], mv = b.mocap_valid[i];
    cols.ex.push(ev ? b.estimate_x_mm[i] : null); cols.ey.push(ev ? b.estimate_y_mm[i] : null);
    cols.mx.push(mv ? b.mocap_x_mm[i] : null); cols.my.push(mv ? b.mocap_y_mm[i] : null);
    for (let c = 0; c < 4; c++) { cols.kv[c].push(kV[c][i]); cols.sv[c].push(sV[c][i]); }
  }
  const tLast = cols.t[cols.t.length - 1];
  let cut = 0;
  while (cut < cols.t.length && cols.t[cut] < tLast - WINDOW_S) cut++;
  if (cut > 0 || cols.t.length && tLast < cols.t[0]) {  // a restarted rig's clock starts again at 0
    if (tLast < cols.t[0]) cut = cols.t.length - n;
    for (const k of ['t', 'rx', 'ry', 'ex', 'ey', 'mx', 'my']) cols[k].splice(0, cut);
    for (let c = 0; c < 4; c++) { cols.kv[c].splice(0, cut); cols.sv[c].splice(0, cut); }
  }
  const st = b.state[n - 1];
  if (st !== S.state) onState(S.state, st);
  S.fault = b.latched_fault[n - 1];
  S.lastKv = kV.map((ch) => ch[n - 1]);
  const allZero = S.lastKv.every((v) => v === 0);
  if (S.estopClickedAt && S.estopZeroMs === null && st === 'estopped' && allZero)
    S.estopZeroMs = performance.now() - S.estopClickedAt;
  S.dirty = true;
}

function draw() {
  if (S.dirty && plots) {
    plots.pos.setData([cols.t, cols.rx, cols.ry, cols.ex, cols.ey, cols.mx, cols.my]);
    plots.kv.setData([cols.t, ...cols.kv]);
    plots.sense.setData([cols.t, ...cols.sv]);
    S.dirty = false;
    S.frames++;
  }
  // No tick for a second: the state shown is the last one known, not the rig's now.
  const stale = !S.authed || performance.now() - S.lastTickAt > 1000;
  S.stale = stale;
  $('state').textContent = stale ? `${S.state}? (no feed)` : S.state;
  $('state').className = 'badge ' + (stale ? 'stale' : S.state);
  $('state').title = stale ? 'no tick from shoulderd for ' + ((performance.now() - S.lastTickAt) / 1000).toFixed(0) + ' s: this was the last state seen' : '';
  $('fault').textContent = S.fault;
  pollGamepad();
  requestAnimationFrame(draw);
}

setInterval(() => {  // frames drawn with new data, per second; and the status line
  S.fps = S.frames; S.frames = 0;
  $('stats').textContent = `${S.fps} frames/s · ${S.ticks} ticks · ${S.gaps} missing · tick ${S.seq}` +
    (S.estopZeroMs !== null ? ` · last e-stop: reply ${S.estopReplyMs?.toFixed(1)} ms, 0 kV seen ${S.estopZeroMs.toFixed(1)} ms` : '');
}, 1000);

function onState(from, to) {
  S.state = to;
  if (S.run && S.run.status === 'running' && from === 'running' && to !== 'running') setTimeout(finishRun, 300);
}

// ---- events, info, lease -------------------------------------------------------------------
function onEvent(e) {
  S.events.push(e);
  if (S.events.length > 500) S.events.shift();
  const t = new Date(e.wall_time_s * 1000).toLocaleTimeString();
  const line = document.createElement('div');
  line.textContent = `${t} ${e.kind}${e.fault ? ' ' + e.fault : ''}: ${e.text}`;
  if (e.kind === 'fault' || e.kind === 'estop') line.style.color = '#c00';
  const log = $('events');
  log.appendChild(line);
  while (log.childNodes.length > 500) log.removeChild(log.firstChild);
  log.scrollTop = log.scrollHeight;
  if (e.kind === 'lease' || e.kind === 'calibration') refreshInfo();
  if (e.kind === 'fault') refreshFaultLog();
}

function updateInfo(info) {
  S.info = info;
  S.holder = info.lease_holder;
  $('holder').textContent = info.lease_holder || 'nobody';
  S.deadmanS = info.deadman_s || 0.5;
  drawPad();
}

async function refreshInfo() { try { updateInfo(await call('GetInfo')); } catch (e) { /* shown by the link badge */ } }
setInterval(() => { if (S.authed) refreshInfo(); }, 2000);

const heartbeatClock = new Worker('/heartbeat.js');
heartbeatClock.onmessage = async () => {
  if (!S.leaseId) return;
  S.heartbeats++;
  try { await call('Heartbeat', { lease_id: S.leaseId }); } catch (e) {
    if (/PERMISSION_DENIED|FAILED_PRECONDITION|NOT_FOUND/.test(e.message)) {
      show('msg', 'lease lost: ' + e.message, true); S.leaseId = ''; stopHeartbeat();
    }
  }
};
function startHeartbeat() {
  // Five a dead-man period: two lost in a row on a busy network still keep the lease.
  heartbeatClock.postMessage(Math.max(50, Math.min(1000, S.deadmanS * 1000 / 5)));
  S.heartbeat = true;
}
function stopHeartbeat() { heartbeatClock.postMessage(0); S.heartbeat = false; }

// Runs an action, showing its outcome; returns its response or null.
async function act(label, fn) {
  try { const r = await fn(); show('msg', label + ': ok' + (r && r.message ? ' (' + r.message + ')' : '')); return r; }
  catch (e) { show('msg', label + ': ' + e.message, true); return null; }
}
const lease = () => ({ lease_id: S.leaseId });

$('connect').onclick = () => connect();
$('take-lease').onclick = () => act('take lease', async () => {
  const l = await call('AcquireLease', { client_name: S.clientName });
  S.leaseId = l.lease_id; S.deadmanS = l.deadman_s; startHeartbeat(); refreshInfo(); return l;
});
$('steal-lease').onclick = () => act('steal lease', async () => {
  const reason = $('reset-reason').value.trim();
  if (!reason) throw new Error('steal: write the reason in the reason field first (it goes into the log)');
  const l = await call('StealLease', { client_name: S.clientName, reason });
  S.leaseId = l.lease_id; S.deadmanS = l.deadman_s; startHeartbeat(); refreshInfo(); return l;
});
$('release-lease').onclick = () => act('release', async () => {
  const r = await call('ReleaseLease', lease()); S.leaseId = ''; stopHeartbeat(); refreshInfo(); return r;
});
$('arm').onclick = () => act('arm', () => call('Arm', lease()));
$('disarm').onclick = () => act('disarm', () => call('Disarm', lease()));
$('cancel').onclick = () => act('cancel', () => call('Cancel', lease()));
$('reset').onclick = () => act('reset', () => call('ResetFault', { ...lease(), reason: $('reset-reason').value }));

function estop() {
  S.estopClickedAt = performance.now(); S.estopReplyMs = null; S.estopZeroMs = null;
  call('EStop', { reason: 'web console e-stop' }).then((r) => {
    S.estopReplyMs = performance.now() - S.estopClickedAt; show('msg', 'E-STOP: ' + (r.message || 'estopped'), true);
  }, (e) => show('msg', 'E-STOP FAILED: ' + e.message, true));
}
$('estop').onclick = estop;
document.addEventListener('keydown', (e) => {
  const typing = e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement;
  if (e.key === 'Escape' || (e.key === ' ' && !typing)) { e.preventDefault(); estop(); }
});

// ---- runs ----------------------------------------------------------------------------------
const SHAPES = {
  lemniscate: [['period_s', 25], ['half_width_mm', 35], ['half_height_mm', 15]],
  star: [['period_s', 40], ['outer_radius_mm', 30], ['inner_radius_mm', 12]],
  circle: [['period_s', 20], ['radius_mm', 20]],
  go_to: [['phi_deg', 20], ['theta_deg', 0], ['duration_s', 3]],
};
function showParams() {
  $('params').innerHTML = '';
  for (const [name, def] of SHAPES[$('shape').value]) {
    const l = document.createElement('label');
    l.textContent = name + ' ';
    const i = document.createElement('input');
    i.type = 'number'; i.value = def; i.id = 'p-' + name; i.className = 'num'; i.step = 'any';
    l.appendChild(i); $('params').appendChild(l); $('params').appendChild(document.createTextNode(' '));
  }
}
$('shape').onchange = showParams;
showParams();

$('run').onclick = () => act('run', async () => {
  const shape = $('shape').value, p = {};
  for (const [name] of SHAPES[shape]) {
    const raw = $('p-' + name).value.trim(), v = Number(raw);
    // An empty field would go out as 0, which for some parameters means "the default".
    if (raw === '' || !Number.isFinite(v)) throw new Error(`${shape}.${name} = "${raw}": enter a number`);
    if (name.endsWith('_deg')) p[name.replace('_deg', '_rad')] = v * Math.PI / 180; else p[name] = v;
  }
  const rep = $('repeats').value.trim();
  if (rep === '' || !Number.isInteger(Number(rep))) throw new Error(`repeats = "${rep}": enter a whole number`);
  const r = await call('RunTrajectory', { ...lease(), [shape]: p, repeats: Number(rep) });
  S.run = { id: r.run_id, status: 'running', duration_s: r.duration_s };
  show('run-status', `running ${r.run_id} (${r.duration_s.toFixed(1)} s of rig time)`);
  return r;
});

async function finishRun() {
  if (!S.run) return;
  const runs = await refreshRuns();
  const r = runs && runs.find((x) => x.run_id === S.run.id);
  if (!r || r.status === 'running') { setTimeout(finishRun, 500); return; }
  Object.assign(S.run, { status: r.status, rmse_mm: r.rmse_mm, estimate_rmse_mm: r.estimate_rmse_mm });
  show('run-status', `${r.run_id}: ${r.status}` + (r.rmse_mm >= 0 ? `, RMSE ${r.rmse_mm.toFixed(2)} mm (reference vs mocap)` : '') +
    (r.estimate_rmse_mm >= 0 ? `, estimate ${r.estimate_rmse_mm.toFixed(2)} mm` : ''), r.status !== 'completed');
}

async function refreshRuns() {
  let runs;
  try { runs = (await call('ListRuns')).runs; } catch (e) { return null; }
  const body = $('runs').querySelector('tbody');
  body.innerHTML = '';
  for (const r of runs.slice().reverse().slice(0, 50)) {
    const tr = document.createElement('tr');
    const cells = [r.run_id, r.status, r.trajectory, r.rmse_mm >= 0 ? r.rmse_mm.toFixed(2) : '—'];
    for (const c of cells) { const td = document.createElement('td'); td.textContent = c; tr.appendChild(td); }
    const files = document.createElement('td');
    for (const f of ['state.csv', 'meta.json']) {
      const a = document.createElement('a'); a.href = '#'; a.textContent = f + ' ';
      a.onclick = (e) => { e.preventDefault(); download(r.run_id, f); };
      files.appendChild(a);
    }
    tr.appendChild(files);
    const fig = document.createElement('td'), b = document.createElement('button');
    b.textContent = 'figure'; b.onclick = () => figure(r.run_id); fig.appendChild(b); tr.appendChild(fig);
    body.appendChild(tr);
  }
  return runs;
}
$('runs-refresh').onclick = refreshRuns;

async function fetchRunFile(id, file) {
  const r = await fetch(`/api/runs/${encodeURIComponent(id)}/${file}`, { headers: S.token ? { Authorization: 'Bearer ' + S.token } : {} });
  if (!r.ok) throw new Error(await r.text());
  return r;
}
async function download(id, file) {
  try {
    const blob = await (await fetchRunFile(id, file)).blob();
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob); a.download = `${id}-${file}`; a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  } catch (e) { show('msg', 'download: ' + e.message, true); }
}

// A run's figure: the reference and the arm (mocap) in the task space's x-y plane,
// and the tracking error over time.
async function figure(id) {
  let text;
  try { text = await (await fetchRunFile(id, 'state.csv')).text(); } catch (e) { show('msg', 'figure: ' + e.message, true); return; }
  const lines = text.trim().split('\n'), head = lines[0].split(',');
  // docs/DATA.md's names; a recording from before schema 2 named the reference ref_x_mm.
  const ix = (n, v1) => (head.indexOf(n) >= 0 ? head.indexOf(n) : head.indexOf(v1));
  const col = { t: ix('t_s'), rx: ix('reference_x_mm', 'ref_x_mm'), ry: ix('reference_y_mm', 'ref_y_mm'),
    mx: ix('mocap_x_mm'), my: ix('mocap_y_mm'), st: ix('state') };
  const rows = lines.slice(1).map((l) => l.split(',')).filter((r) => r[col.st] === 'running');
  const num = (r, k) => Number(r[col[k]]);
  const c = document.createElement('canvas'); c.width = 800; c.height = 300; c.id = 'figure-canvas';
  const g = c.getContext('2d');
  const xs = rows.flatMap((r) => [num(r, 'rx'), num(r, 'mx')]).filter(Number.isFinite);
  const ys = rows.flatMap((r) => [num(r, 'ry'), num(r, 'my')]).filter(Number.isFinite);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const sc = Math.min(280 / (x1 - x0 || 1), 280 / (y1 - y0 || 1));
  const path = (kx, ky, color) => {
    g.strokeStyle = color; g.beginPath();
    rows.forEach((r, i) => { const X = 10 + (num(r, kx) - x0) * sc, Y = 290 - (num(r, ky) - y0) * sc; i ? g.lineTo(X, Y) : g.moveTo(X, Y); });
    g.stroke();
  };
  path('rx', 'ry', '#000'); path('mx', 'my', COLORS[3]);
  const err = rows.map((r) => Math.hypot(num(r, 'rx') - num(r, 'mx'), num(r, 'ry') - num(r, 'my')));
  const emax = Math.max(...err.filter(Number.isFinite), 1e-9);
  g.strokeStyle = COLORS[0]; g.beginPath();
  err.forEach((e, i) => { const X = 320 + i * 470 / Math.max(1, err.length - 1), Y = 290 - e / emax * 270; i ? g.lineTo(X, Y) : g.moveTo(X, Y); });
  g.stroke();
  g.fillStyle = '#000';
  g.fillText(`${id}: x-y, reference (black) and mocap (red)`, 10, 12);
  g.fillText(`|x-y error| over time, max ${emax.toFixed(2)} mm`, 320, 12);
  $('run-figure').replaceChildren(c);
}

async function refreshFaultLog() {
  try {
    const r = await call('GetFaultLog', { max_entries: 50 });
    $('faultlog').textContent = r.json_lines.slice().reverse().join('\n') || '(no faults)';
  } catch (e) { $('faultlog').textContent = e.message; }
}
$('faultlog-refresh').onclick = refreshFaultLog;

// ---- calibration ---------------------------------------------------------------------------
$('calibrate').onclick = () => act('calibrate', async () => {
  show('cal-status', 'starting');
  const fail = (e) => { show('cal-status', e.message, true); throw e; };
  const r = await call(null, { ...lease(), duration_s: Number($('cal-duration').value) }, 'calibrate', (p) => {
    $('cal-progress').value = p.fraction;
    show('cal-status', `${p.phase} ${(p.fraction * 100).toFixed(0)} %, ${p.samples} samples` +
      (p.phase === 'loaded' ? `, held-out RMSE phi ${p.test_rmse_phi_deg.toFixed(2)}°, theta ${p.test_rmse_theta_deg.toFixed(2)}°` : '') +
      (p.message ? ' — ' + p.message : ''), p.phase === 'failed');
  }).catch(fail);
  refreshInfo();
  return r;
});

// ---- teleoperation -------------------------------------------------------------------------
// The pad maps to joint angles: right is +phi, up is +theta, its circle 95 % of the cone the rig
// accepts (the estimator's calibrated region on self-sensing). shoulderd validates every setpoint
// again and filters it (speed, acceleration, jerk) inside the loop.
function padLimitRad() {
  const info = S.info || {};
  let lim = (info.motion_limits && info.motion_limits.cone_half_angle_rad) || Math.PI / 4;
  if (info.feedback === 'self-sensing' && info.estimator_covered_cone_deg > 0)
    lim = Math.min(lim, info.estimator_covered_cone_deg * Math.PI / 180);
  return 0.95 * lim;
}
function drawPad() {
  const c = $('pad'), g = c.getContext('2d'), R = c.width / 2 - 6;
  g.clearRect(0, 0, c.width, c.height);
  g.strokeStyle = S.teleop ? '#2a6' : '#999'; g.lineWidth = 2;
  g.beginPath(); g.arc(c.width / 2, c.height / 2, R, 0, 2 * Math.PI); g.stroke();
  g.strokeStyle = '#ccc'; g.lineWidth = 1;
  g.beginPath(); g.moveTo(c.width / 2, 6); g.lineTo(c.width / 2, c.height - 6); g.moveTo(6, c.height / 2); g.lineTo(c.width - 6, c.height / 2); g.stroke();
  const lim = padLimitRad();
  const dot = (phi, theta, color, r) => {
    g.fillStyle = color; g.beginPath();
    g.arc(c.width / 2 + phi / lim * R, c.height / 2 - theta / lim * R, r, 0, 2 * Math.PI); g.fill();
  };
  if (S.padTarget) dot(S.padTarget.phi_rad, S.padTarget.theta_rad, '#d62728', 6);
}
function padToTarget(ev) {
  const c = $('pad'), rect = c.getBoundingClientRect(), R = c.width / 2 - 6;
  let u = (ev.clientX - rect.left - c.width / 2) / R, v = -(ev.clientY - rect.top - c.height / 2) / R;
  const n = Math.hypot(u, v);
  if (n > 1) { u /= n; v /= n; }
  const lim = padLimitRad();
  setTarget(u * lim, v * lim);
}
function setTarget(phi, theta) {
  S.padTarget = { phi_rad: phi, theta_rad: theta };
  drawPad();
}
$('pad').addEventListener('pointerdown', (e) => { S.padDown = true; $('pad').setPointerCapture(e.pointerId); padToTarget(e); });
$('pad').addEventListener('pointermove', (e) => { if (S.padDown) padToTarget(e); });
$('pad').addEventListener('pointerup', () => { S.padDown = false; });

let gamepadActive = false, gamepadEstopHeld = false;
function pollGamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) {
    if (!p) continue;
    // Button 1 is e-stop, whatever the stick does, once per press (not once per frame held).
    const down = !!(p.buttons && p.buttons[1] && p.buttons[1].pressed);
    if (down && !gamepadEstopHeld) estop();
    gamepadEstopHeld = down;
    if (p.axes.length < 2) continue;
    const [u, v] = [p.axes[0], -p.axes[1]];
    const n = Math.hypot(u, v);
    if (n < 0.1) { gamepadActive = false; continue; }  // dead zone: the stick at rest sends nothing
    gamepadActive = true;
    const k = Math.min(1, n) / n, lim = padLimitRad();
    setTarget(u * k * lim, v * k * lim);
  }
}

// While the pad is held (or the stick is off centre), the target goes to shoulderd 30 times a
// second. Released, nothing is sent: after service.teleop.hold_after_s the arm stops and holds.
setInterval(() => {
  if (!S.teleop || !S.padTarget || !(S.padDown || gamepadActive)) return;
  try { send({ type: 'teleop', setpoint: { joint: S.padTarget } }); S.teleopSent++; } catch (e) { /* closed */ }
}, 33);

function onTeleopFeedback(f) {
  S.teleopFeedback = f;
  const refused = f.refusals.length ? ' — refused: ' + f.refusals[f.refusals.length - 1].reason : '';
  show('teleop-status', `${f.holding ? 'holding' : 'following'} · ${f.setpoints_accepted} accepted, ${f.setpoints_refused} refused` + refused,
    f.refusals.length > 0);
}
$('teleop-start').onclick = () => act('teleop', async () => {
  const r = await call(null, { lease_id: S.leaseId, state_rate_Hz: 20 }, 'teleop_start');
  S.teleop = true; drawPad();
  show('teleop-status', 'started: drag on the pad');
  return r;
});
// Cancel brakes through the session's own filter and ends it; closing the stream without it
// would ramp the rig down as the dead-man does.
$('teleop-stop').onclick = () => act('teleop stop', () => call('Cancel', lease()));

window.addEventListener('load', () => { makePlots(); drawPad(); requestAnimationFrame(draw); });
window.addEventListener('resize', () => {
  if (!plots) return;
  const w = Math.max(400, $('plots').clientWidth - 10);
  for (const p of Object.values(plots)) p.setSize({ width: w, height: 170 });
});
