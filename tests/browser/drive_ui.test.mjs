// Browser tests of `uail drive-ui` in headless Chromium (Debian's package).
//
// One server, one page, in order: the page loads with the token and draws a
// non-empty canvas (screenshot checked); scripted key presses drive 30 s of
// simulated time in demonstrate mode and the dataset holds those expert
// frames (input-to-action latency measured on the way); "train on what I
// drove" makes a model, which drives the next episode in UAIL mode with a
// low η; the takeover request is raised, scripted input takes over, and the
// recorded frames and takeover events match.
//
// UAIL_BIN names the binary (default ../../target/release/uail); results go
// to out/ (screenshot, latency.json).

import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { spawn } from "node:child_process";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const here = path.dirname(fileURLToPath(import.meta.url));
const BIN = process.env.UAIL_BIN || path.resolve(here, "../../target/release/uail");
const OUT = path.join(here, "out");
fs.mkdirSync(OUT, { recursive: true });
const root = fs.mkdtempSync(path.join(os.tmpdir(), "uail-browser-"));
const data = path.join(root, "data");

let server, url, browser, page;

function startServer(args) {
  return new Promise((resolve, reject) => {
    const proc = spawn(BIN, ["drive-ui", "--port", "0", ...args], { stdio: ["ignore", "pipe", "inherit"] });
    let buf = "";
    const timer = setTimeout(() => reject(new Error("no URL printed")), 120000);
    proc.stdout.on("data", (d) => {
      buf += d.toString();
      const m = buf.match(/http:\/\/\S+/);
      if (m) { clearTimeout(timer); resolve({ proc, url: m[0] }); }
    });
    proc.on("exit", (code) => reject(new Error("server exited with " + code)));
  });
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const ui = (expr) => page.evaluate(expr);
async function waitFor(fn, what, timeout = 60000) {
  const t0 = Date.now();
  for (;;) {
    const v = await page.evaluate(fn);
    if (v) return v;
    if (Date.now() - t0 > timeout) {
      const seen = await page.evaluate(() => JSON.stringify({ errors: window.uail.errors, train: window.uail.train, status: window.uail.status }));
      throw new Error("timed out waiting for " + what + "; page saw " + seen);
    }
    await sleep(50);
  }
}
// The dataset as a reader sees it: `manifest.json` plus the complete lines of
// the journal it names (docs/DATASET.md); the server folds the journal into
// the manifest only when it closes the dataset.
function manifest() {
  const m = JSON.parse(fs.readFileSync(path.join(data, "manifest.json"), "utf8"));
  if (!m.journal) return m;
  const text = fs.readFileSync(path.join(data, m.journal), "utf8");
  for (const line of text.slice(0, text.lastIndexOf("\n") + 1).split("\n").filter((l) => l)) {
    const record = JSON.parse(line);
    if (record.episode) m.episodes.push(record.episode);
  }
  return m;
}
function log(id) {
  return JSON.parse(fs.readFileSync(path.join(data, "human", String(id).padStart(6, "0") + ".json"), "utf8"));
}
const quantile = (xs, q) => { const s = xs.slice().sort((a, b) => a - b); return s[Math.min(s.length - 1, Math.floor(q * s.length))]; };

before(async () => {
  ({ proc: server, url } = await startServer([
    "--data", data, "--town", "town1", "--npcs", "10", "--eta", "0", "--train-epochs", "3", "--seed", "3",
  ]));
  browser = await chromium.launchPersistentContext(fs.mkdtempSync(path.join(os.tmpdir(), "uail-chromium-")), {
    executablePath: "/usr/bin/chromium",
    headless: true,
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync"],
    viewport: { width: 1280, height: 720 },
  });
  page = browser.pages()[0] || await browser.newPage();
  page.on("pageerror", (e) => console.error("page error:", e.message));
});

after(async () => {
  if (browser) await browser.close();
  if (server) server.kill("SIGINT");
  await sleep(300);
  fs.rmSync(root, { recursive: true, force: true });
});

test("the page needs the token, loads with it and renders a non-empty canvas", async () => {
  const base = url.split("?")[0];
  assert.equal((await page.goto(base)).status(), 403);
  assert.equal((await page.goto(base + "?token=" + "0".repeat(32))).status(), 403);
  assert.equal((await page.goto(url)).status(), 200);
  await waitFor(() => window.uail.mapReady && window.uail.status && window.uail.connected, "map and status");
  // --train-epochs fills the epochs field once; afterwards the field is the person's.
  await waitFor(() => document.getElementById("epochs").value === "3", "the epochs field from --train-epochs 3");
  await page.fill("#epochs", "5");
  await page.click("#start");
  await waitFor(() => window.uail.states >= 5, "frames");
  assert.equal(await page.inputValue("#epochs"), "5", "a status message overwrote the person's epochs");
  await page.fill("#epochs", "3");
  await page.click("#pause");
  await sleep(300);
  const shot = await page.locator("#view").screenshot({ path: path.join(OUT, "drive-ui.png") });
  // Decode the screenshot in the page and look at its pixels.
  const stats = await page.evaluate(async (b64) => {
    const img = new Image();
    img.src = "data:image/png;base64," + b64;
    await img.decode();
    const c = document.createElement("canvas");
    c.width = img.width; c.height = img.height;
    const x = c.getContext("2d"); x.drawImage(img, 0, 0);
    const d = x.getImageData(0, 0, c.width, c.height).data;
    const colours = new Set(); let lit = 0;
    for (let i = 0; i < d.length; i += 4) {
      colours.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
      if (d[i] + d[i + 1] + d[i + 2] > 3 * 30) lit++;
    }
    return { w: c.width, h: c.height, colours: colours.size, lit: lit / (d.length / 4) };
  }, shot.toString("base64"));
  console.log("screenshot", stats);
  assert.ok(stats.w > 400 && stats.h > 300, JSON.stringify(stats));
  assert.ok(stats.colours >= 5, "too few colours: " + JSON.stringify(stats));
  assert.ok(stats.lit > 0.3, "canvas mostly empty: " + JSON.stringify(stats));
  // The ego (red while the model drives, green while the person does) is on it.
  const who = await page.textContent("#who");
  assert.equal(who, "YOU DRIVE");
});

test("scripted keys drive 30 s of simulated time in demonstrate mode; the dataset holds those expert frames", async () => {
  await page.click("#end");
  await waitFor(() => window.uail.status && window.uail.status.status.episodes >= 1, "first episode recorded");
  const before = manifest();
  const framesBefore = before.episodes.reduce((a, e) => a + e.frames, 0);
  const statesBefore = await ui(() => window.uail.states);
  await page.click("#start");
  await page.focus("body");
  // 30 s at 10 Hz: press and release throttle and steering on a schedule.
  const plan = ["ArrowUp", "ArrowUp", "KeyW", "ArrowLeft", "ArrowUp", "KeyD", "ArrowDown", "ArrowRight", "KeyA", "ArrowUp"];
  let k = 0;
  while ((await ui(() => window.uail.states)) - statesBefore < 300) {
    const key = plan[k++ % plan.length];
    await page.keyboard.down(key);
    await sleep(250 + (k % 4) * 60);
    await page.keyboard.up(key);
    await sleep(120 + (k % 3) * 50);
  }
  await page.click("#pause");
  await sleep(400); // frames already on the wire
  const driven = (await ui(() => window.uail.states)) - statesBefore;
  await page.click("#end");
  await waitFor(() => window.uail.status && !window.uail.status.running, "paused");
  await sleep(500);
  const after = manifest();
  const fresh = after.episodes.slice(before.episodes.length);
  const frames = fresh.reduce((a, e) => a + e.frames, 0);
  console.log(`demonstrate: ${driven} frames driven (${(driven / 10).toFixed(1)} s simulated), ${frames} labelled frames in ${fresh.length} episodes`);
  assert.ok(driven >= 300);
  assert.equal(frames, driven, "every driven frame is a label");
  assert.equal(after.episodes.reduce((a, e) => a + e.frames, 0), framesBefore + driven);
  for (const e of fresh) {
    const l = log(e.id);
    assert.equal(l.mode, "demonstrate");
    assert.equal(l.expert, "person");
    assert.equal(l.frames.length, e.frames);
    assert.ok(l.frames.every((f) => f.controller === "expert" && f.labelled && f.input_seq !== null));
    assert.ok(fs.existsSync(path.join(data, e.file)));
  }
  const lat = await ui(() => window.uail.latencies);
  const result = {
    samples: lat.length, median_ms: quantile(lat, 0.5), p95_ms: quantile(lat, 0.95),
    max_ms: Math.max(...lat), mean_ms: lat.reduce((a, b) => a + b, 0) / lat.length,
  };
  console.log("input-to-action latency", JSON.stringify(result));
  fs.writeFileSync(path.join(OUT, "latency.json"), JSON.stringify(result, null, 2));
  assert.ok(lat.length >= 20, "too few latency samples: " + lat.length);
  assert.ok(result.median_ms <= 100, "median input-to-action latency above one frame: " + JSON.stringify(result));
});

test("train on what I drove; in UAIL with a low η the page asks for a takeover and scripted input takes over", async () => {
  const episodesBefore = manifest().episodes.length;
  await page.fill("#epochs", "3");
  await page.click("#train");
  await waitFor(() => window.uail.train, "training progress");
  const done = await waitFor(() => window.uail.train && window.uail.train.state !== "running" && window.uail.train, "training finished", 300000);
  assert.equal(done.state, "done", JSON.stringify(done));
  assert.equal(done.epoch, 3);
  // The new model drives the next episode, in UAIL (the session was demonstrating).
  const status = await waitFor(() => window.uail.status && window.uail.status.status.model && window.uail.status.status, "model loaded");
  assert.equal(status.model, done.model);
  assert.equal(status.mode, "uail");
  assert.equal(status.eta, 0);
  await page.click("#start");
  await waitFor(() => document.getElementById("alert").classList.contains("on"), "takeover alert");
  const alertAt = await ui(() => window.uail.takeoverShownAt);
  await page.screenshot({ path: path.join(OUT, "drive-ui-takeover.png") });
  assert.equal(await page.textContent("#who"), "MODEL DRIVES");
  assert.ok(await page.isVisible("#alert"));
  await sleep(700); // the person's reaction
  const pressAt = await ui(() => performance.now());
  await page.keyboard.down("ArrowUp");
  await waitFor(() => window.uail.last && window.uail.last.takeover === "active" && window.uail.last.controller === "expert", "takeover active");
  assert.equal(await page.textContent("#who"), "YOU DRIVE");
  assert.ok(!(await page.isVisible("#alert")));
  await sleep(1500);
  await page.keyboard.up("ArrowUp");
  await page.click("#pause");
  await page.click("#end");
  await sleep(800);
  const fresh = manifest().episodes.slice(episodesBefore);
  assert.ok(fresh.length >= 1, "no episode recorded");
  const entry = fresh[0];
  const l = log(entry.id);
  // The person's throttle can end the episode on its own (a collision, the
  // goal) before the scripted pause; the page then drives the next one, which
  // "end" records too. Only then may there be more than one.
  if (fresh.length > 1) {
    console.log(`the takeover episode ended by itself (${l.outcome}); ${fresh.length - 1} more recorded after it`);
    assert.notEqual(l.outcome, "ended", "two episodes although the first was ended by the page");
  }
  assert.equal(l.mode, "uail");
  assert.equal(l.model, done.model);
  assert.equal(l.takeovers.length, 1, JSON.stringify(l.takeovers));
  const t = l.takeovers[0];
  assert.equal(t.initiated_by, "gate");
  assert.equal(t.requested_step, 0); // η = 0: the first window reaches it
  assert.ok(t.responded_step > 0);
  // The recorded reaction time is what the page waited, within a frame or two.
  const waited = (pressAt - alertAt) / 1000;
  console.log(`takeover: requested at step ${t.requested_step}, answered at step ${t.responded_step}, reaction ${t.reaction_s.toFixed(3)} s (page waited ${waited.toFixed(3)} s)`);
  assert.ok(Math.abs(t.reaction_s - waited) < 0.25, `reaction ${t.reaction_s} vs ${waited}`);
  for (const f of l.frames) {
    if (f.step < t.responded_step) assert.ok(f.controller === "agent" && !f.labelled, JSON.stringify(f));
    else assert.ok(f.controller === "expert" && f.labelled && f.input_seq !== null, JSON.stringify(f));
  }
  assert.equal(l.frames.filter((f) => f.labelled).length, entry.frames);
  assert.ok(entry.frames >= 10, "the person drove " + entry.frames + " frames");
  assert.ok(fs.statSync(path.join(data, "models", done.model)).isFile(), "the model is one file in DATA/models");
});

test("a wheel with pedals (Gamepad API) is mapped with dead zones and the mapping is remembered", async () => {
  // Chromium has no real pad here: stand in for navigator.getGamepads.
  await page.evaluate(() => {
    window.fakePad = { index: 0, id: "Fake wheel", connected: true, axes: [0, 1, -1], buttons: [] };
    navigator.getGamepads = () => [window.fakePad];
  });
  await page.selectOption("#mode", "demonstrate");
  await page.click("#apply");
  await waitFor(() => window.uail.status.status.mode === "demonstrate", "demonstrate mode");
  await waitFor(() => document.querySelector('#device option[value="pad:0"]'), "pad listed");
  await page.selectOption("#device", "pad:0");
  const set = async (id, v) => { await page.fill(id, v); await page.dispatchEvent(id, "change"); };
  await set("#steer-src", "axis:0"); await set("#steer-dz", "0.1");
  await set("#thr-src", "axis:2"); await page.selectOption("#thr-rest", "-1"); await set("#thr-dz", "0");
  await set("#brk-src", "axis:1"); await page.selectOption("#brk-rest", "1"); await set("#brk-dz", "0.05");
  await page.click("#start");
  // Wheel half right, throttle pedal half down (-1 at rest), brake released (+1 at rest).
  await page.evaluate(() => { window.fakePad.axes = [0.55, 1, 0]; });
  const s = await waitFor(() => window.uail.last && Math.abs(window.uail.last.executed[1] - 0.5) < 1e-3 && window.uail.last, "pedal input executed");
  assert.ok(Math.abs(s.executed[0] - 0.5) < 1e-3, JSON.stringify(s.executed)); // (0.55 - 0.1) / 0.9
  assert.equal(s.controller, "expert");
  // Inside the dead zone the wheel reads zero; the brake subtracts.
  await page.evaluate(() => { window.fakePad.axes = [0.08, 0, -1]; });
  const b = await waitFor(() => window.uail.last && window.uail.last.executed[1] < -0.4 && window.uail.last, "brake executed");
  assert.equal(b.executed[0], 0);
  assert.ok(Math.abs(b.executed[1] + (0.5 - 0.05) / 0.95) < 1e-3, JSON.stringify(b.executed));
  await page.click("#pause");
  await page.reload();
  await waitFor(() => window.uail.status, "reloaded");
  assert.equal(await page.inputValue("#thr-src"), "axis:2");
  assert.equal(await page.inputValue("#brk-rest"), "1");
  assert.equal(await page.inputValue("#steer-dz"), "0.1");
});
