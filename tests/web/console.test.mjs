// The operator console in a real browser (issue 14, item 3): Debian's chromium, headless, against
// shoulder-web and shoulderd on the simulated rig. ctest -L web.
import { test, before, after, afterEach } from 'node:test';
import assert from 'node:assert/strict';
import http from 'node:http';
import { startRig, until, TOKENS, selfSigned, startWeb, runWeb } from './harness.mjs';
import path from 'node:path';
const tokensPath = () => path.join(rig.dir, 'tokens.yaml');

let rig;
before(async () => { rig = await startRig(); });
after(async () => { if (rig) await rig.stop(); });
afterEach(async () => { await rig.tidy(); });

async function armed(page) {
  await until(page, () => hasel.authed, null, 'the token accepted');
  await page.click('#take-lease');
  await until(page, () => !!hasel.leaseId, null, 'the lease taken');
  await page.click('#arm');
  await until(page, () => hasel.state === 'armed', null, 'Armed');
}

test('a wrong token is refused with a clear message, and gets no feed', async () => {
  const page = await rig.page('not-a-token-at-all-0123');
  await until(page, () => /refused the token/.test(document.getElementById('login-msg').textContent), null, 'the refusal shown');
  const msg = await page.textContent('#login-msg');
  assert.match(msg, /UNAUTHENTICATED/);
  await page.waitForTimeout(300);
  assert.equal(await page.evaluate(() => hasel.ticks), 0, 'a refused tab got ticks');
  // The refused socket is closed (it holds no slot); Connect again opens a new one.
  await until(page, () => hasel.ws && hasel.ws.readyState === WebSocket.CLOSED, null, 'the refused socket closed');
  await page.fill('#token', TOKENS.observer);
  await page.click('#connect');
  await until(page, () => hasel.authed && hasel.ticks > 0, null, 'a second Connect with a good token');
  await page.close();
});

test('the page loads and the plots advance, every tick drawn', async () => {
  const page = await rig.page(TOKENS.observer, 'observer');
  await until(page, () => hasel.ticks > 400 && hasel.frames + hasel.fps > 0, null, 'ticks arriving and frames drawn');
  const seq0 = await page.evaluate(() => hasel.seq);
  await until(page, (s) => hasel.seq > s + 100, seq0, 'the feed advancing');
  const s = await page.evaluate(() => ({ gaps: hasel.gaps, ticks: hasel.ticks, role: document.getElementById('login-msg').textContent }));
  assert.match(s.role, /observer/);
  // Loopback, one tab: the gateway drops a batch only for a tab half a second behind.
  assert.ok(s.gaps <= s.ticks * 0.01, `ticks missing from the plots: ${s.gaps} of ${s.ticks}`);
  // An observer may watch but not move the rig.
  await page.click('#take-lease');
  await until(page, () => /PERMISSION_DENIED/.test(document.getElementById('msg').textContent), null, 'the observer refused');
  // Teleop too: the reply is the stream's refusal, never an "ok" before it.
  await page.evaluate(() => { document.getElementById('msg').textContent = ''; });
  await page.click('#teleop-start');
  await until(page, () => /teleop: PERMISSION_DENIED/.test(document.getElementById('msg').textContent), null,
    'the observer\'s teleop refused');
  assert.equal(await page.evaluate(() => hasel.teleop), false);
  await page.close();
});

test('take the lease, arm, run a lemniscate: it completes with its RMSE shown', async () => {
  const page = await rig.page();
  await armed(page);
  await page.selectOption('#shape', 'lemniscate');
  await page.fill('#p-period_s', '');  // empty: refused in the page, naming the field (not sent as 0)
  await page.click('#run');
  await until(page, () => /lemniscate\.period_s = "": enter a number/.test(document.getElementById('msg').textContent), null,
    'the empty field refused');
  assert.equal(await page.evaluate(() => hasel.run), null);
  await page.fill('#p-period_s', '6');
  await page.fill('#p-half_width_mm', '20');
  await page.fill('#p-half_height_mm', '10');
  await page.click('#run');
  await until(page, () => hasel.run && hasel.run.status === 'running', null, 'the run accepted');
  await until(page, () => hasel.run.status !== 'running', null, 'the run finished', 60000);
  const run = await page.evaluate(() => hasel.run);
  assert.equal(run.status, 'completed');
  assert.ok(run.rmse_mm > 0 && run.rmse_mm < 5, `RMSE ${run.rmse_mm} mm`);
  assert.match(await page.textContent('#run-status'), /completed, RMSE \d+\.\d\d mm/);
  // The run is listed with its files, and its figure draws from the downloaded state.csv.
  await page.click('#runs-refresh');
  await page.click(`#runs tbody tr:has-text("${run.id}") button`);
  await until(page, () => !!document.getElementById('figure-canvas'), null, 'the run\'s figure');
  await page.click('#disarm');
  await until(page, () => hasel.state === 'disarmed', null, 'Disarmed');
  await page.click('#release-lease');
  await until(page, () => !hasel.leaseId, null, 'released');
  await page.close();
});

test('dragging the teleop pad moves the arm, within the limits', async () => {
  const page = await rig.page();
  await armed(page);
  const limits = await page.evaluate(() => hasel.info.motion_limits);
  await page.click('#teleop-start');
  await until(page, () => hasel.teleop && hasel.teleopFeedback && hasel.teleopFeedback.started, null, 'the teleop session running');
  const pad = await page.locator('#pad').boundingBox();
  const cx = pad.x + pad.width / 2, cy = pad.y + pad.height / 2;
  const before = await page.evaluate(() => ({ ...hasel.teleopFeedback.state.reference }));
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  // Drag to the right, then to far beyond the pad's edge (the pad clamps it inside the cone).
  for (let i = 1; i <= 20; i++) { await page.mouse.move(cx + i * 8, cy - i * 2); await page.waitForTimeout(30); }
  await page.mouse.move(cx + 400, cy - 100);
  await until(page, () => hasel.teleopFeedback && hasel.teleopFeedback.setpoints_used > 5, null, 'setpoints used by the loop');
  // The arm follows: the reference moves toward +x; speed, cone and kV stay within the limits.
  const samples = [];
  for (let k = 0; k < 20; k++) {
    samples.push(await page.evaluate(() => {
      const f = hasel.teleopFeedback.state;
      return { x: f.reference.x_mm, y: f.reference.y_mm, z: f.reference.z_mm, t: f.t_s, kV: f.commanded_kV };
    }));
    await page.waitForTimeout(100);
  }
  await page.mouse.up();
  const info = await page.evaluate(() => hasel.info);
  const lm = info.l_m_mm, cone = limits.cone_half_angle_rad;
  // The pad's target: phi at 95 % of the cone, theta a quarter of that: the tip goes far in +x.
  const moved = Math.max(...samples.map((s) => Math.hypot(s.x - before.x_mm, s.y - before.y_mm)));
  console.log(`# teleop: the reference moved ${moved.toFixed(1)} mm; last ${JSON.stringify(samples[samples.length - 1])}`);
  assert.ok(moved > 20, `the reference moved only ${moved.toFixed(2)} mm while the pad was dragged to its edge`);
  for (const s of samples) {
    const angle = Math.acos(Math.min(1, Math.abs(s.z) / lm));
    assert.ok(angle <= cone + 1e-6, `the reference left the cone: ${(angle * 180 / Math.PI).toFixed(1)} deg`);
    for (const v of s.kV) assert.ok(v >= 0 && v <= 5.5, `commanded ${v} kV`);
  }
  for (let k = 1; k < samples.length; k++) {
    const a = samples[k - 1], b = samples[k];
    if (b.t <= a.t) continue;
    const v = Math.hypot(b.x - a.x, b.y - a.y, b.z - a.z) / (b.t - a.t);
    assert.ok(v <= limits.max_speed_mm_per_s * 1.02, `reference speed ${v.toFixed(1)} mm/s over ${limits.max_speed_mm_per_s}`);
  }
  // A gamepad's left stick (the Gamepad API, faked in the page): full left drives the target to
  // the pad's left edge; back in the dead zone nothing more is sent.
  const atDrag = await page.evaluate(() => ({ ...hasel.teleopFeedback.state.reference, n: hasel.teleopSent }));
  await page.evaluate(() => {
    window.__stick = [-1, 0];
    navigator.getGamepads = () => [{ axes: window.__stick, buttons: [{ pressed: false }, { pressed: false }] }];
  });
  await until(page, (a) => {
    const r = hasel.teleopFeedback.state.reference;
    return hasel.teleopSent > a.n + 10 && Math.hypot(r.x_mm - a.x_mm, r.y_mm - a.y_mm) > 20;
  }, atDrag, 'the arm following the gamepad\'s stick');
  await page.evaluate(() => { window.__stick = [0.02, -0.03]; });
  await page.waitForTimeout(200);
  const idle = await page.evaluate(() => hasel.teleopSent);
  await page.waitForTimeout(300);
  assert.equal(await page.evaluate(() => hasel.teleopSent), idle, 'setpoints sent with the stick in its dead zone');
  await page.click('#teleop-stop');
  await until(page, () => !hasel.teleop, null, 'the teleop session ended', 20000);
  await until(page, () => hasel.state === 'armed', null, 'Armed again after the session');
  // Its button 1 is e-stop, with the stick at rest, once per press however long it is held.
  const stop = await page.evaluate(() => hasel.estopClickedAt);
  await page.evaluate(() => {
    navigator.getGamepads = () => [{ axes: [0, 0], buttons: [{ pressed: false }, { pressed: true }] }];
  });
  await until(page, () => hasel.state === 'estopped', null, 'EStopped by the gamepad\'s button 1');
  const first = await page.evaluate(() => hasel.estopClickedAt);
  assert.ok(first > stop);
  await page.waitForTimeout(300);
  assert.equal(await page.evaluate(() => hasel.estopClickedAt), first, 'a held button sent e-stop again');
  await page.evaluate(() => { navigator.getGamepads = () => []; });
  await page.fill('#reset-reason', 'web test: gamepad e-stop checked');
  await page.click('#reset');
  await until(page, () => hasel.state === 'disarmed', null, 'Disarmed after the reset');
  await page.click('#release-lease');
  await until(page, () => !hasel.leaseId, null, 'released');
  await page.close();
});

test('clicking e-stop reaches EStopped and 0 kV, without the lease; a reset clears it', async () => {
  const holder = await rig.page();
  await armed(holder);
  const other = await rig.page(TOKENS.operator, 'another operator');  // holds no lease
  await until(other, () => hasel.authed && hasel.ticks > 0, null, 'the second tab streaming');
  await other.click('#estop');
  await until(other, () => hasel.state === 'estopped' && hasel.estopZeroMs !== null, null, 'EStopped at 0 kV');
  const t = await other.evaluate(() => ({ reply: hasel.estopReplyMs, zero: hasel.estopZeroMs }));
  console.log(`# e-stop click: reply ${t.reply?.toFixed(1)} ms, 0 kV seen in the page ${t.zero.toFixed(1)} ms`);
  // Space works too, from the holder's tab.
  await holder.fill('#reset-reason', 'web test: e-stop checked');
  await holder.click('#reset');
  await until(holder, () => hasel.state === 'disarmed', null, 'Disarmed after the reset');
  await holder.click('#arm');
  await until(holder, () => hasel.state === 'armed', null, 'Armed');
  await holder.locator('#plots').click();
  await holder.keyboard.press('Space');
  await until(holder, () => hasel.state === 'estopped', null, 'EStopped by Space');
  await holder.click('#reset');
  await until(holder, () => hasel.state === 'disarmed', null, 'Disarmed after the second reset');
  await holder.click('#release-lease');
  await until(holder, () => !hasel.leaseId, null, 'released');
  await holder.close();
  await other.close();
});

test('closing the tab mid-run ramps the rig down (the dead-man)', async () => {
  const watcher = await rig.page(TOKENS.observer, 'watcher');
  const page = await rig.page();
  await armed(page);
  await page.selectOption('#shape', 'lemniscate');
  await page.click('#run');  // the paper's 25 s lemniscate
  await until(watcher, () => hasel.state === 'running', null, 'Running');
  await page.close();  // no more heartbeats
  await until(watcher, () => hasel.fault === 'deadman', null, 'the dead-man latched', 20000);
  await until(watcher, () => hasel.state === 'fault', null, 'Fault');
  // Ramped down: every commanded kV reaches 0 (the supervisor's slew-limited ramp).
  await until(watcher, () => hasel.lastKv && hasel.lastKv.every((v) => v === 0), null, 'every commanded kV at 0', 20000);
  // The event log shows the fault.
  await until(watcher, () => hasel.events.some((e) => e.kind === 'fault' && e.fault === 'deadman'), null, 'the deadman event');
  await watcher.close();
});

// A WebSocket upgrade by hand: the HTTP status, and the socket when it was upgraded (101).
function upgrade(url, headers = {}) {
  const u = new URL(url);
  return new Promise((resolve, reject) => {
    const req = http.request({ host: u.hostname, port: u.port, path: '/ws', headers: {
      Connection: 'Upgrade', Upgrade: 'websocket', 'Sec-WebSocket-Version': '13', 'Sec-WebSocket-Key': 'dGhlIHNhbXBsZSBub25jZQ==',
      ...headers } });
    req.on('response', (r) => { r.resume(); resolve({ status: r.statusCode }); });
    req.on('upgrade', (r, socket) => resolve({ status: 101, socket }));
    req.on('error', reject);
    req.end();
  });
}

test('a page from another origin cannot open the console\'s WebSocket', async () => {
  assert.equal((await upgrade(rig.url, { Origin: 'http://evil.example' })).status, 403);
  const same = await upgrade(rig.url, { Origin: rig.url });
  assert.equal(same.status, 101);
  same.socket.destroy();
});

test('a DNS-rebinding page is refused: Host and Origin must be this console\'s names', async () => {
  const u = new URL(rig.url);
  const get = (host) => new Promise((resolve, reject) => {
    http.get({ host: u.hostname, port: u.port, path: '/', headers: { Host: host } }, (r) => { r.resume(); resolve(r.statusCode); })
      .on('error', reject);
  });
  assert.equal(await get(`evil.example:${u.port}`), 421);
  assert.equal(await get(`localhost:${u.port}`), 200);
  assert.equal((await upgrade(rig.url, { Host: `evil.example:${u.port}`, Origin: `http://evil.example:${u.port}` })).status, 421);
  const local = await upgrade(rig.url, { Host: `localhost:${u.port}`, Origin: `http://localhost:${u.port}` });
  assert.equal(local.status, 101, 'the console by the name localhost');
  local.socket.destroy();
});

test('sockets that never authenticate are closed after --hello-timeout-s and cannot fill the console', async () => {
  const web = await startWeb(rig, ['--listen', '127.0.0.1:0', '--hello-timeout-s', '1'], 'shoulder-web-hello.log');
  rig.procs.push(web.proc);
  const silent = [];
  for (let i = 0; i < 16; i++) silent.push(await upgrade(web.match[1]));
  assert.ok(silent.every((x) => x.status === 101));
  const refused = await upgrade(web.match[1]);
  assert.equal(refused.status, 503, '16 sockets waiting to authenticate: the 17th waits');
  // Each is closed by the gateway after the timeout (a bounded wait on the condition).
  await Promise.all(silent.map((x) => new Promise((resolve, reject) => {
    const t = setTimeout(() => reject(new Error('a socket that never said hello was still open after 10 s')), 10000);
    x.socket.on('close', () => { clearTimeout(t); resolve(); });
    x.socket.resume();
  })));
  const again = await upgrade(web.match[1]);
  assert.equal(again.status, 101);
  again.socket.destroy();
});

test('past --max-tabs, another WebSocket is refused (503): connections cannot grow the gateway', async () => {
  const web = await startWeb(rig, ['--listen', '127.0.0.1:0', '--max-tabs', '2'], 'shoulder-web-max.log');
  rig.procs.push(web.proc);
  const a = await upgrade(web.match[1]), b = await upgrade(web.match[1]);
  assert.deepEqual([a.status, b.status], [101, 101]);
  assert.equal((await upgrade(web.match[1])).status, 503);
  a.socket.destroy();
  // The slot comes back once the gateway sees the close (a bounded wait on the condition).
  let again;
  for (let i = 0; i < 100; i++) {
    again = await upgrade(web.match[1]);
    if (again.status === 101) break;
    await new Promise((r) => setTimeout(r, 50));
  }
  assert.equal(again.status, 101);
  again.socket.destroy();
  b.socket.destroy();
});

test('/metrics serves the rig\'s figures in Prometheus text', async () => {
  const page = await rig.page(TOKENS.observer, 'viewer');
  await until(page, () => hasel.ticks > 0, null, 'streaming');
  const r = await fetch(rig.url + '/metrics', { headers: { Authorization: 'Bearer ' + TOKENS.observer } });
  const text = await r.text();
  for (const m of ['hasel_up 1', 'hasel_web_viewers 1', 'hasel_loop_rate_hz 200', 'hasel_loop_overruns_total',
    'hasel_loop_wake_jitter_p99_seconds', 'hasel_mocap_connected{source="sim"} 1', 'hasel_lease_held'])
    assert.ok(text.includes(m), `/metrics lacks ${m}:\n${text}`);
  // Without a token, shoulderd (which has tokens here) answers nothing: hasel_up 0, and why.
  const bare = await (await fetch(rig.url + '/metrics')).text();
  assert.match(bare, /^# GetInfo: UNAUTHENTICATED/);
  assert.ok(bare.includes('hasel_up 0'));
  assert.ok(!/hasel_(supervisor_state|faults_total|web_)/.test(bare), `a refused scrape learned the rig's state:\n${bare}`);
});

test('over TLS: the console serves HTTPS and its feed comes over WSS', async () => {
  const { cert, key } = selfSigned(rig.dir);
  const web = await startWeb(rig, ['--listen', '127.0.0.1:0', '--tls-cert', cert, '--tls-key', key], 'shoulder-web-tls.log');
  rig.procs.push(web.proc);
  const url = web.match[1];
  assert.match(url, /^https:\/\/127\.0\.0\.1:\d+$/);
  const ctx = await rig.browser.newContext({ ignoreHTTPSErrors: true });
  const page = await ctx.newPage();
  try {
    await page.goto(url);
    await page.fill('#token', TOKENS.observer);
    await page.click('#connect');
    await until(page, () => hasel.authed && hasel.ticks > 50, null, 'ticks over WSS');
    // The page's origin is https, and a plaintext request to the TLS port gets no page.
    const plain = await fetch(url.replace('https:', 'http:')).then((r) => r.status, (e) => 'refused: ' + e.cause?.code);
    assert.notEqual(plain, 200);
  } finally {
    await ctx.close();
  }
});

test('a non-loopback console without TLS, or whose shoulderd takes no token, is refused at start', () => {
  let r = runWeb(['--target', rig.target, '--listen', '0.0.0.0:0']);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /--listen 0\.0\.0\.0:0: a non-loopback address needs TLS/);
  const { cert, key } = selfSigned(rig.dir);
  // This shoulderd has tokens: with TLS, the start-up check passes (then --listen on a port).
  // A shoulderd that takes calls without a token is refused: none answers on port 1 here, and
  // "did not answer" is refused the same way.
  r = runWeb(['--target', '127.0.0.1:1', '--listen', '0.0.0.0:0', '--tls-cert', cert, '--tls-key', key]);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /needs a shoulderd that requires tokens, but 127\.0\.0\.1:1 did not answer/);
  r = runWeb(['--target', rig.target, '--listen', '127.0.0.1:0', '--tls-cert', tokensPath(), '--tls-key', key]);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /--tls-cert .*tokens\.yaml: not a PEM certificate chain/);
  r = runWeb(['--target', rig.target, '--listen', '127.0.0.1:0', '--web-root', '/nonexistent']);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /--web-root \/nonexistent: has no index\.html/);
  r = runWeb(['--target', rig.target, '--listen', '127.0.0.1:99999']);
  assert.equal(r.status, 2);
  assert.match(r.stderr, /port "99999" is not 0\.\.65535/);
});

test('the page reconnects by itself when the gateway restarts', async () => {
  let web = await startWeb(rig, ['--listen', '127.0.0.1:0'], 'shoulder-web-restart1.log');
  const url = web.match[1];
  const page = await rig.browser.newPage();
  try {
    await page.goto(url);
    await page.fill('#token', TOKENS.observer);
    await page.click('#connect');
    await until(page, () => hasel.authed && hasel.ticks > 0, null, 'streaming from the first gateway');
    web.proc.kill('SIGKILL');
    await until(page, () => !hasel.authed && /reconnecting/.test(document.getElementById('link').textContent), null,
      'the page saying it reconnects');
    await until(page, () => /no feed/.test(document.getElementById('state').textContent), null,
      'the state badge marked as the last one seen, not the rig\'s now');
    web = await startWeb(rig, ['--listen', url.replace('http://', '')], 'shoulder-web-restart2.log');
    rig.procs.push(web.proc);
    const t0 = await page.evaluate(() => hasel.ticks);
    await until(page, (t) => hasel.authed && hasel.ticks > t + 50, t0, 'streaming again from the restarted gateway');
  } finally {
    await page.close();
  }
});

test('no page script error in any test', () => {
  assert.deepEqual(rig.pageErrors, []);
});
