// The web console's figures (issue 14 item 5; docs/PERFORMANCE.md, "The web console"):
//   node bench/web_console.mjs [--clicks 100] [--browsers 10] [--seconds 10] [--screenshots docs/figures]
// shoulderd on the simulated rig in real time (no tokens, loopback) and shoulder-web, both from
// build/bin; Debian's chromium headless through playwright-core. It prints one JSON object:
//   - e-stop: click -> EStop's reply, and click -> the page's first tick at EStopped with every
//     commanded kV 0, over --clicks clicks, each from Armed;
//   - the page's frame rate (frames drawn with new data) during a lemniscate;
//   - newest-tick-to-page latency with 1 and --browsers tabs (one chromium, a context each);
//   - with --screenshots DIR: the console during a run, PNG.
import { spawn } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const source = path.resolve(path.dirname(new URL(import.meta.url).pathname), '..');
const { chromium } = createRequire(path.join(source, 'clients/web/package.json'))('playwright-core');
const arg = (name, def) => { const i = process.argv.indexOf('--' + name); return i > 0 ? process.argv[i + 1] : def; };
const clicks = Number(arg('clicks', 100)), browsers = Number(arg('browsers', 10)), seconds = Number(arg('seconds', 10));
const shots = arg('screenshots', '');

function start(cmd, args, re) {
  const p = spawn(cmd, args, { stdio: ['ignore', 'pipe', 'inherit'] });
  return new Promise((resolve, reject) => {
    let out = '';
    p.stdout.on('data', (d) => { out += d; const m = out.match(re); if (m) resolve({ proc: p, m }); });
    p.on('exit', (c) => reject(new Error(`${cmd} exited ${c}`)));
  });
}
const pct = (a, q) => { const s = [...a].sort((x, y) => x - y); return s[Math.min(s.length - 1, Math.floor(q * s.length))]; };
const summary = (a) => ({ n: a.length, p50_ms: +pct(a, 0.5).toFixed(2), p99_ms: +pct(a, 0.99).toFixed(2), max_ms: +Math.max(...a).toFixed(2) });
const wait = (page, fn, what, ms = 30000) => page.waitForFunction(fn, null, { timeout: ms, polling: 10 }).catch(() => { throw new Error(what); });

const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'hasel-webbench-'));
const sd = await start(path.join(source, 'build/bin/shoulderd'), ['--listen', '127.0.0.1:0', '--runs-dir', path.join(dir, 'runs')], /listening on (\S+)/);
const web = await start(path.join(source, 'build/bin/shoulder-web'), ['--target', sd.m[1], '--listen', '127.0.0.1:0'], /serving on (\S+)/);
const url = web.m[1];
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: ['--no-sandbox', '--disable-gpu',
  '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'] });
const out = { url, host: os.cpus()[0].model, cores: os.cpus().length };
try {
  const open = async (ctx) => {
    const page = await ctx.newPage();
    await page.goto(url);
    await page.click('#connect');
    await wait(page, () => hasel.authed && hasel.ticks > 0, 'connected');
    return page;
  };
  const ctx0 = await browser.newContext({ viewport: { width: 1500, height: 1050 } });
  const page = await open(ctx0);
  await page.click('#take-lease');
  await wait(page, () => !!hasel.leaseId, 'lease');

  // E-stop from Armed, --clicks times.
  const reply = [], zero = [];
  for (let i = 0; i < clicks; i++) {
    await page.click('#arm');
    await wait(page, () => hasel.state === 'armed' && hasel.lastKv && hasel.lastKv.some((v) => v > 0), 'armed at non-zero kV');
    await page.click('#estop');
    await wait(page, () => hasel.state === 'estopped' && hasel.estopZeroMs !== null && hasel.estopReplyMs !== null, 'estopped');
    const t = await page.evaluate(() => ({ r: hasel.estopReplyMs, z: hasel.estopZeroMs }));
    reply.push(t.r); zero.push(t.z);
    await page.fill('#reset-reason', 'bench');
    await page.click('#reset');
    await wait(page, () => hasel.state === 'disarmed', 'reset');
  }
  out.estop_click_to_reply = summary(reply);
  out.estop_click_to_zero_kV_in_page = summary(zero);

  // A lemniscate; frame rate and one tab's latency meanwhile; the screenshot.
  await page.click('#arm');
  await wait(page, () => hasel.state === 'armed', 'armed');
  await page.click('#run');
  await wait(page, () => hasel.state === 'running', 'running');
  await page.evaluate(() => { hasel.latencyMs.length = 0; hasel.gaps = 0; hasel.ticks = 0; });
  const fps = [];
  for (let s = 0; s < seconds; s++) { await page.waitForTimeout(1000); fps.push(await page.evaluate(() => hasel.fps)); }
  const one = await page.evaluate(() => ({ l: hasel.latencyMs.slice(), gaps: hasel.gaps, ticks: hasel.ticks }));
  out.frames_per_s = { min: Math.min(...fps), mean: +(fps.reduce((a, b) => a + b, 0) / fps.length).toFixed(1) };
  out.tick_to_page_1_tab = { ...summary(one.l), ticks: one.ticks, missing: one.gaps };
  if (shots) {
    fs.mkdirSync(shots, { recursive: true });
    await page.screenshot({ path: path.join(shots, 'web-console.png'), fullPage: true });
  }

  // --browsers tabs, each in its own context, during the same run.
  const tabs = [];
  for (let i = 0; i < browsers; i++) tabs.push(await open(await browser.newContext()));
  for (const t of tabs) await t.evaluate(() => { hasel.latencyMs.length = 0; hasel.gaps = 0; hasel.ticks = 0; });
  await page.waitForTimeout(seconds * 1000);
  const all = [];
  let missing = 0, ticks = 0;
  for (const t of tabs) {
    const r = await t.evaluate(() => ({ l: hasel.latencyMs.slice(), gaps: hasel.gaps, ticks: hasel.ticks, fps: hasel.fps }));
    all.push(...r.l); missing += r.gaps; ticks += r.ticks;
  }
  out[`tick_to_page_${browsers}_tabs`] = { ...summary(all), ticks, missing };
  await page.click('#cancel');
} finally {
  await browser.close();
  web.proc.kill('SIGTERM');
  sd.proc.kill('SIGTERM');
}
console.log(JSON.stringify(out, null, 1));
