// The browser tests' rig: shoulderd (simulated rig, with tokens) and shoulder-web on free ports,
// and Debian's chromium driven headless by playwright-core (no browser is downloaded).
// Every wait is on a condition with a bound, and says what the rig did when it times out.
import { spawn, spawnSync } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const here = path.dirname(new URL(import.meta.url).pathname);
export const source = path.resolve(here, '../..');
const require = createRequire(path.join(source, 'clients/web/package.json'));
export const { chromium } = require('playwright-core');

export const TOKENS = { observer: 'observer-token-0123456789', operator: 'operator-token-0123456789' };

function need(name) {
  const v = process.env[name];
  if (!v) throw new Error(`${name} is not set (ctest sets it: ctest -L web)`);
  return v;
}

// Starts a process and resolves with the first stdout line matching `re`.
function start(cmd, args, re, log) {
  const p = spawn(cmd, args, { stdio: ['ignore', 'pipe', 'pipe'] });
  const err = fs.createWriteStream(log);
  p.stderr.pipe(err);
  return new Promise((resolve, reject) => {
    let out = '';
    const timer = setTimeout(() => reject(new Error(`${path.basename(cmd)} printed no "${re}" in 120 s; stdout: ${out}; see ${log}`)), 120000);
    p.stdout.on('data', (d) => {
      out += d;
      const m = out.match(re);
      if (m) { clearTimeout(timer); resolve({ proc: p, match: m }); }
    });
    p.on('exit', (code) => { clearTimeout(timer); reject(new Error(`${path.basename(cmd)} exited ${code} before "${re}"; see ${log}`)); });
  });
}

// A self-signed certificate for 127.0.0.1, for the TLS test (openssl, from setup.sh).
export function selfSigned(dir) {
  const cert = path.join(dir, 'web.crt'), key = path.join(dir, 'web.key');
  const r = spawnSync('openssl', ['req', '-x509', '-newkey', 'rsa:2048', '-nodes', '-days', '2', '-subj', '/CN=127.0.0.1',
    '-addext', 'subjectAltName=IP:127.0.0.1', '-keyout', key, '-out', cert], { encoding: 'utf8' });
  if (r.status !== 0) throw new Error('openssl: ' + r.stderr);
  return { cert, key };
}

// Starts another shoulder-web on the rig's shoulderd with these flags.
export function startWeb(rig, args, log) {
  return start(need('SHOULDER_WEB'), ['--target', rig.target, ...args], /serving on (\S+)/, path.join(rig.dir, log));
}

// Runs shoulder-web to its exit (a refused start): its exit code and stderr.
export function runWeb(args) {
  const r = spawnSync(need('SHOULDER_WEB'), args, { encoding: 'utf8', timeout: 30000 });
  return { status: r.status, stderr: r.stderr };
}

export async function startRig({ timeScale = 4 } = {}) {
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'hasel-web-'));
  const tokens = path.join(dir, 'tokens.yaml');
  fs.writeFileSync(tokens, 'tokens:\n' + Object.entries(TOKENS).map(([r, t]) => `  - {name: ${r}-user, role: ${r}, token: "${t}"}\n`).join(''));
  const sd = await start(need('SHOULDERD'), ['--listen', '127.0.0.1:0', '--time-scale', String(timeScale), '--runs-dir',
    path.join(dir, 'runs'), '--tokens', tokens], /listening on (\S+)/, path.join(dir, 'shoulderd.log'));
  const target = sd.match[1];
  const web = await start(need('SHOULDER_WEB'), ['--target', target, '--listen', '127.0.0.1:0'], /serving on (\S+)/,
    path.join(dir, 'shoulder-web.log'));
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
  const rig = {
    dir, target, url: web.match[1], browser, procs: [],
    async page(token = TOKENS.operator, name = 'web test') {
      const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
      page.on('pageerror', (e) => { rig.pageErrors.push(String(e)); });
      // A resource that failed to load (a 404 favicon, a CSP refusal) is an error too.
      page.on('console', (m) => { if (m.type() === 'error') rig.pageErrors.push('console: ' + m.text()); });
      rig.pages.push(page);
      await page.goto(rig.url);
      await page.fill('#token', token);
      await page.fill('#client-name', name);
      await page.click('#connect');
      return page;
    },
    pageErrors: [],
    pages: [],
    // After each test: its tabs closed, and the rig back to Disarmed with no lease, whatever the
    // test left (a failed test must not fail the next ones).
    async tidy() {
      for (const p of rig.pages.splice(0)) await p.close().catch(() => {});
      // Already tidy (Disarmed, nobody holds the lease)? /metrics says so without a tab.
      const m = await fetch(rig.url + '/metrics', { headers: { Authorization: 'Bearer ' + TOKENS.operator } }).then((r) => r.text(), () => '');
      if (m.includes('hasel_supervisor_state{state="disarmed"} 1') && /hasel_lease_held\{holder=""\} 0/.test(m)) return;
      const page = await rig.page(TOKENS.operator, 'tidy');
      rig.pages.length = 0;
      try {
        await until(page, () => hasel.authed && hasel.ticks > 0 && hasel.info, null, 'tidy: streaming');
        const clean = await page.evaluate(() => hasel.state === 'disarmed' && !hasel.info.lease_holder);
        if (clean) return;
        for (let i = 0; i < 40 && !(await page.evaluate(() => !!hasel.leaseId)); i++) {
          await page.click('#take-lease');
          await page.waitForTimeout(250);
        }
        if (['fault', 'estopped'].includes(await page.evaluate(() => hasel.state))) {
          await page.fill('#reset-reason', 'web test tidy-up');
          await page.click('#reset');
        }
        await page.waitForTimeout(200);
        if (['armed', 'running', 'stopping'].includes(await page.evaluate(() => hasel.state))) await page.click('#disarm');
        await until(page, () => hasel.state === 'disarmed', null, 'tidy: Disarmed');
        await page.click('#release-lease');
        await until(page, () => !hasel.leaseId, null, 'tidy: released');
      } finally {
        await page.close();
      }
    },
    async stop() {
      await browser.close().catch(() => {});
      const all = [web.proc, sd.proc, ...rig.procs];
      for (const p of all) p.kill('SIGTERM');
      await Promise.all(all.map((p) => new Promise((r) => (p.exitCode !== null ? r() : p.on('exit', r)))));
    },
  };
  return rig;
}

// Waits for fn() (run in the page) to be truthy; on timeout, throws with what the page knew.
export async function until(page, fn, arg, what, timeoutMs = 30000) {
  try {
    await page.waitForFunction(fn, arg, { timeout: timeoutMs, polling: 50 });
  } catch (e) {
    const s = await page.evaluate(() => ({ state: hasel.state, fault: hasel.fault, ticks: hasel.ticks, lease: !!hasel.leaseId,
      msg: document.getElementById('msg').textContent, run: document.getElementById('run-status').textContent,
      login: document.getElementById('login-msg').textContent, teleop: document.getElementById('teleop-status').textContent })).catch(() => ({}));
    throw new Error(`${what}: not within ${timeoutMs / 1000} s; the page saw ${JSON.stringify(s)}`);
  }
}

export const state = (page) => page.evaluate(() => hasel.state);
