// Browser test of the demo page: Playwright (playwright-core) drives Debian's headless
// Chromium against a real `zsg serve` on the fixture bundle. Screenshots go to target/artifacts/.

import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { execFileSync, spawn } from "node:child_process";
import { createInterface } from "node:readline";
import { chmodSync, copyFileSync, mkdirSync, mkdtempSync, readdirSync, readFileSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { chromium } from "playwright-core";

const root = new URL("../../", import.meta.url).pathname;
const bundle = process.env.ZSG_TEST_BUNDLE || `${root}target/fixture-bundle`;
const artifacts = `${root}target/artifacts`;
let server, base, browser;

// A stand-in for the trainer (`python -m zsg_train fewshot`): it reports progress through the
// job's stages, pausing in training, and ends saying the result is better, naming a copy of the
// fixture bundle under another name; the page's loop is under test here, not the training.
function fakeTrainer(dir) {
  const tuned = `${dir}/tuned`;
  mkdirSync(tuned);
  for (const f of readdirSync(bundle)) copyFileSync(`${bundle}/${f}`, `${tuned}/${f}`);
  const m = JSON.parse(readFileSync(`${tuned}/manifest.json`, "utf8"));
  m.name = "zsg-fixture-tuned";
  writeFileSync(`${tuned}/manifest.json`, JSON.stringify(m));
  const report = JSON.stringify({ n: 2, before: 0.5, after: 1.0, gained: 1, lost: 0, p_value: 1.0, better: true, bundle: tuned });
  const progress = (stage, step) => `echo '{"stage": "${stage}", "step": ${step}, "steps": 4, "loss": 0.4, "eta_s": 2, "message": "better: 1 held-out query gained, 0 lost", "report": ${stage === "done" ? report : "null"}}' > "$W/p.tmp" && mv "$W/p.tmp" "$W/progress.json"`;
  const script = `#!/bin/sh\nwhile [ "$1" != "--work" ]; do shift; done\nW="$2"\n${progress("training", 1)}\nsleep 1\n${progress("training", 3)}\nsleep 1\n${progress("done", 4)}\n`;
  writeFileSync(`${dir}/python`, script);
  chmodSync(`${dir}/python`, 0o755);
  return `${dir}/python`;
}

before(async () => {
  mkdirSync(artifacts, { recursive: true });
  const tmp = mkdtempSync(`${tmpdir()}/zsg-browser-`);
  const args = ["serve", "--port", "0", "--model", bundle, "--capture-dir", `${tmp}/captures`, "--finetune-dir", `${tmp}/jobs`, "--train-python", fakeTrainer(tmp)];
  server = spawn(`${root}target/release/zsg`, args, { stdio: ["ignore", "pipe", "inherit"] });
  const lines = createInterface({ input: server.stdout });
  base = await new Promise((resolve, reject) => {
    let addr = null;
    lines.on("line", (l) => {
      if (!addr && l.includes("http://")) addr = "http://" + l.split("http://")[1].split(/\s/)[0];
      if (l === "ready") resolve(addr);
    });
    server.on("exit", (c) => reject(new Error(`server exited ${c}`)));
  });
  browser = await launch([]);
});

const chromiumArgs = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"];

function launch(extra) {
  return chromium.launch({ executablePath: process.env.CHROMIUM || "/usr/bin/chromium", args: [...chromiumArgs, ...extra] });
}

after(async () => {
  await browser?.close();
  server?.kill();
});

async function apiAnswer(sample, query) {
  const r = await post(sample, query);
  assert.equal(r.status, 200);
  return r.json();
}

async function post(sample, query) {
  const [rgb, depth] = await Promise.all(["rgb", "depth"].map((k) => fetch(`${base}/samples/${sample}/${k}.png`).then((r) => r.blob())));
  const f = new FormData();
  f.append("image", rgb, "image.png");
  f.append("query", query);
  f.append("top_k", "1");
  f.append("min_score", "0");
  f.append("depth", depth, "depth.png");
  return fetch(`${base}/ground`, { method: "POST", body: f });
}

// A sample and phrase whose best box holds a real cloud (any model: we ask the API first).
async function pickCase() {
  for (const sample of [0, 1, 2, 3]) {
    for (const query of ["the red mug", "the mug", "pick up the red mug", "mug"]) {
      const a = await (await post(sample, query)).json();
      if ((a.boxes[0]?.cloud?.points ?? 0) >= 300) return { sample, query };
    }
  }
  throw new Error("no sample gives a cloud of 300 points");
}

test("upload a sample scene, type a phrase, see the API's box drawn and the 3-D view rendered", async () => {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  const requests = [];
  const consoleErrors = [];
  page.on("request", (r) => requests.push(r.url()));
  page.on("console", (m) => m.type() === "error" && consoleErrors.push(m.text()));
  page.on("pageerror", (e) => consoleErrors.push(String(e)));
  const { sample, query } = await pickCase();
  await page.goto(base + "/");
  await page.getByRole("button", { name: new RegExp(`^${sample + 1}\\.`) }).click();
  await page.waitForFunction(() => document.getElementById("summary").textContent.includes("depth loaded"));
  await page.getByLabel("Phrase").fill(query);
  await page.getByLabel("Phrase").press("Enter");
  await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
  const { answer, drawn } = await page.evaluate(() => window.zsgDemo);
  const api = await apiAnswer(sample, query);
  assert.deepEqual(answer.boxes, api.boxes, "the page got a different answer than the API for the same input");
  assert.equal(drawn.length, api.boxes.length);
  // Which part of the model answered is shown (a rendered sample: the ZSG network).
  assert.equal(api.route, "zsg_network");
  assert.match(await page.locator("#route").textContent(), /^Found by: the ZSG network/);
  const b = api.boxes[0];
  for (const [got, want] of [[drawn[0].x, b.x1], [drawn[0].y, b.y1], [drawn[0].x + drawn[0].w, b.x2], [drawn[0].y + drawn[0].h, b.y2]]) {
    assert.ok(Math.abs(got - want * drawn[0].scale) < 0.5, `drawn ${got} vs ${want * drawn[0].scale}`);
  }
  // The 3-D view: visible and not blank.
  await page.waitForFunction(() => window.zsgDemo.rendered3d, null, { timeout: 20000 });
  assert.ok(await page.locator("#cloud-panel").isVisible());
  const lit = await page.evaluate(() => {
    const src = document.getElementById("cloud");
    const c = document.createElement("canvas");
    c.width = src.width;
    c.height = src.height;
    const ctx = c.getContext("2d");
    ctx.drawImage(src, 0, 0);
    const d = ctx.getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) if (Math.abs(d[i] - 17) + Math.abs(d[i + 1] - 17) + Math.abs(d[i + 2] - 17) > 30) n++;
    return n;
  });
  assert.ok(lit > 50, `the 3-D view looks blank (${lit} lit pixels)`);
  // The object's oriented box is drawn where the answer puts it, in the view's flipped frame.
  const drawnBox = await page.evaluate(() => window.zsgDemo.orientedBox);
  const ob = api.boxes[0].cloud.oriented_box;
  assert.ok(ob && drawnBox, "the answer's oriented box is drawn in the 3-D view");
  const [cx, cy, cz] = ob.centre;
  const [qx, qy, qz, qw] = ob.rotation;
  for (const [got, want] of [...drawnBox.position.map((v, i) => [v, [cx, -cy, -cz][i]]), ...drawnBox.quaternion.map((v, i) => [v, [qx, -qy, -qz, qw][i]])]) {
    assert.ok(Math.abs(got - want) < 1e-5, `drawn box ${JSON.stringify(drawnBox)} vs the answer's ${JSON.stringify(ob)}`);
  }
  assert.ok((await page.locator("#download").getAttribute("href")).startsWith("blob:"));
  await page.screenshot({ path: `${artifacts}/demo-result.png`, fullPage: true });
  // Server errors appear as readable text on the page.
  await page.getByLabel("Phrase").fill("?!");
  await page.getByLabel("Phrase").press("Enter");
  await page.waitForFunction(() => document.getElementById("error").textContent.length > 0);
  const err = await page.locator("#error").textContent();
  assert.match(err, /422 empty_query: the query has no words/);
  await page.screenshot({ path: `${artifacts}/demo-error.png` });
  // Only our own origin was contacted, and nothing was logged as an error.
  const foreign = requests.filter((u) => !u.startsWith(base) && !u.startsWith("blob:") && !u.startsWith("data:"));
  assert.deepEqual(foreign, [], "requests outside the server's origin");
  assert.deepEqual(consoleErrors.filter((e) => !/422/.test(e)), [], "console errors");
  await page.close();
});

test("keyboard: labelled controls, Tab reaches the phrase box, Enter submits", async () => {
  const page = await browser.newPage();
  await page.goto(base + "/");
  for (const label of ["Phrase", "Boxes", "Min score", "CLAHE", "Image", "Depth"]) {
    assert.equal(await page.getByLabel(label, { exact: true }).count(), 1, `no control labelled ${label}`);
  }
  await page.getByRole("button", { name: /^2\./ }).focus();
  await page.keyboard.press("Enter");
  await page.waitForFunction(() => document.activeElement?.id === "query", null, { timeout: 10000 });
  await page.keyboard.press("Enter");
  await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
  await page.close();
});

test("with ZSG_API_KEY set, the key typed into the page is what lets it ground", async () => {
  const keyed = spawn(`${root}target/release/zsg`, ["serve", "--port", "0", "--model", bundle, "--api-key", "s3cret"], { stdio: ["ignore", "pipe", "inherit"] });
  try {
    const lines = createInterface({ input: keyed.stdout });
    const url = await new Promise((resolve) => {
      let addr = null;
      lines.on("line", (l) => {
        if (!addr && l.includes("http://")) addr = "http://" + l.split("http://")[1].split(/\s/)[0];
        if (l === "ready") resolve(addr);
      });
    });
    const page = await browser.newPage();
    await page.goto(url + "/");
    await page.getByRole("button", { name: /^1\./ }).click();
    await page.getByLabel("Phrase").fill("mug");
    await page.getByLabel("Phrase").press("Enter");
    await page.waitForFunction(() => document.getElementById("error").textContent.length > 0);
    assert.match(await page.locator("#error").textContent(), /401 unauthorized/);
    await page.getByLabel("API key").fill("s3cret");
    await page.getByLabel("API key").dispatchEvent("change");
    await page.getByLabel("Phrase").press("Enter");
    await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
    assert.equal(await page.evaluate(() => sessionStorage.getItem("zsg-api-key")), "s3cret", "the key is kept for the tab");
    await page.close();
  } finally {
    keyed.kill();
  }
});

test("on a server beyond loopback without ZSG_ADMIN_KEY, the page grounds and says why teaching is off", async () => {
  const exposed = spawn(`${root}target/release/zsg`, ["serve", "--host", "0.0.0.0", "--port", "0", "--model", bundle], { stdio: ["ignore", "pipe", "inherit"] });
  try {
    const lines = createInterface({ input: exposed.stdout });
    const port = await new Promise((resolve) => {
      let p = null;
      lines.on("line", (l) => {
        if (!p && l.includes("http://")) p = /:(\d+)/.exec(l.split("http://")[1])[1];
        if (l === "ready") resolve(p);
      });
    });
    const url = `http://127.0.0.1:${port}`;
    const page = await browser.newPage();
    await page.goto(url + "/");
    await page.waitForFunction(() => window.zsgDemo.teachingOff === true, null, { timeout: 10000 });
    assert.ok(await page.locator("#teach-off").isVisible(), "the page says why teaching is off");
    assert.match(await page.locator("#teach-off").textContent(), /ZSG_ADMIN_KEY/);
    assert.ok(await page.locator("#finetune").isDisabled());
    // Grounding still works, and the answer offers no teaching buttons.
    await page.getByRole("button", { name: /^1\./ }).click();
    await page.getByLabel("Phrase").fill("mug");
    await page.getByLabel("Phrase").press("Enter");
    await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
    assert.ok(!(await page.locator("#teach").isVisible()), "no teaching buttons under the answer");
    // The server refuses what the page no longer offers.
    const r = await fetch(`${url}/finetune`, { method: "POST", body: "{}", headers: { "Content-Type": "application/json" } });
    assert.equal(r.status, 403);
    assert.equal((await r.json()).error_type, "administration_off");
    await page.close();
  } finally {
    exposed.kill();
  }
});

test("correct a wrong box by dragging, save it, see the count rise, fine-tune, and see the new model in the header", async () => {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(base + "/");
  await page.getByRole("button", { name: /^1\./ }).click();
  await page.waitForFunction(() => document.getElementById("summary").textContent.includes("loaded"));
  await page.getByLabel("Phrase").fill("the bowl");
  await page.getByLabel("Phrase").press("Enter");
  await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
  const before = await page.evaluate(() => window.zsgDemo.captures);
  await page.getByRole("button", { name: /Wrong/ }).click();
  const view = await page.locator("#view").boundingBox();
  await page.mouse.move(view.x + view.width * 0.1, view.y + view.height * 0.2);
  await page.mouse.down();
  await page.mouse.move(view.x + view.width * 0.3, view.y + view.height * 0.5, { steps: 5 });
  await page.mouse.up();
  await page.getByRole("button", { name: "Save this box as a sample" }).click();
  await page.waitForFunction((n) => window.zsgDemo.captures === n + 1, before);
  const sample = await (await fetch(`${base}/captures`)).json().then((l) => l.samples.at(-1));
  // The dragged box, in the image's own pixels (the canvas may be drawn smaller).
  const img = await page.evaluate(() => [window.zsgDemo.answer.image.width, window.zsgDemo.answer.image.height]);
  assert.equal(sample.query, "the bowl");
  assert.ok(Math.abs(sample.boxes[0][0] - img[0] * 0.1) <= 3 && Math.abs(sample.boxes[0][3] - img[1] * 0.5) <= 3, JSON.stringify(sample.boxes));
  assert.equal(await page.locator("#thumbs img").count(), before + 1);
  // The answer was right for another phrase: one click keeps it.
  await page.getByRole("button", { name: /Right/ }).click();
  await page.waitForFunction((n) => window.zsgDemo.captures === n + 2, before);
  await page.getByRole("button", { name: "Fine-tune on these samples" }).click();
  await page.waitForFunction(() => document.getElementById("job-status").textContent.includes("step"), null, { timeout: 10000 });
  const midway = await page.locator("#job-progress").evaluate((p) => p.value);
  await page.waitForFunction(() => window.zsgDemo.job?.state === "deployed", null, { timeout: 20000 });
  await page.waitForFunction(() => document.getElementById("model").textContent.includes("zsg-fixture-tuned@"), null, { timeout: 5000 });
  assert.equal(await page.locator("#job-progress").evaluate((p) => p.value), 1);
  assert.ok(midway > 0 && midway < 1, `the bar moved through the job (${midway})`);
  assert.match(await page.locator("#job-status").textContent(), /deployed: better.*50% → 100%/);
  await page.screenshot({ path: `${artifacts}/teach.png` });
  assert.deepEqual(errors, []);
  await page.close();
});

test("a sample scene's depth does not follow the user's own photo, and the teaching buttons go with the answer they teach from", async () => {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  const sent = [];
  page.on("request", (r) => r.url().endsWith("/ground") && sent.push(r.postData() || ""));
  await page.goto(base + "/");
  await page.getByRole("button", { name: /^1\./ }).click();
  await page.waitForFunction(() => document.getElementById("summary").textContent.includes("depth loaded"));
  await page.getByLabel("Phrase").fill("the bowl");
  await page.getByLabel("Phrase").press("Enter");
  await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
  assert.ok(await page.locator("#teach").isVisible(), "an answered frame can be taught from");
  // The user's own photo (another size than the sample's depth): loaded without that depth.
  await page.locator("#image-file").setInputFiles(`${root}tests/data/clahe/scene_320x240_in.png`);
  await page.waitForFunction(() => document.getElementById("summary").textContent === "Image loaded.");
  assert.ok(!(await page.locator("#teach").isVisible()), "the old answer's buttons left with it");
  await page.getByLabel("Phrase").press("Enter");
  await page.waitForFunction(() => window.zsgDemo.answer !== null, null, { timeout: 20000 });
  assert.ok(!sent.at(-1).includes('name="depth"'), "the sample's depth went along with the user's photo");
  assert.equal(await page.locator("#error").textContent(), "", "no depth_size_mismatch");
  assert.equal(await page.evaluate(() => window.zsgDemo.answer.image.width), 320);
  // A request that fails leaves nothing to teach from: the buttons are gone, not saving the old box.
  await page.getByLabel("Phrase").fill("?!");
  await page.getByLabel("Phrase").press("Enter");
  await page.waitForFunction(() => document.getElementById("error").textContent.length > 0);
  assert.ok(!(await page.locator("#teach").isVisible()), "the buttons outlived a failed request");
  assert.equal(await page.evaluate(() => window.zsgDemo.answer), null);
  assert.deepEqual(errors, []);
  await page.close();
});

test("live webcam, from Chromium's fake camera playing rendered frames: boxes drawn, the rate shown, a capture taken from the stream", async () => {
  const tmp = mkdtempSync(`${tmpdir()}/zsg-camera-`);
  execFileSync(`${root}target/release/zsg`, ["synth", "--out", `${tmp}/frames`, "--scenes", "4", "--seed", "7"]);
  execFileSync(process.env.PYTHON || "python3", [`${root}tools/fake_camera.py`, "--data", `${tmp}/frames`, "--out", `${tmp}/camera.y4m`]);
  const cam = await launch(["--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream", `--use-file-for-fake-video-capture=${tmp}/camera.y4m`]);
  try {
    const page = await cam.newPage({ viewport: { width: 1400, height: 1000 } });
    const errors = [];
    page.on("pageerror", (e) => errors.push(String(e)));
    await page.goto(base + "/");
    await page.waitForFunction(() => typeof window.zsgDemo.captures === "number");
    const before = await page.evaluate(() => window.zsgDemo.captures);
    await page.getByLabel("Phrase").fill("the mug");
    await page.getByRole("button", { name: "Live webcam" }).click();
    await page.waitForFunction(() => window.zsgDemo.live?.results >= 10, null, { timeout: 60000 });
    const live = await page.evaluate(() => ({ ...window.zsgDemo.live, drawn: window.zsgDemo.drawn }));
    assert.ok(live.boxes.length > 0 && live.drawn.length === live.boxes.length, `boxes drawn: ${JSON.stringify(live)}`);
    const summary = await page.locator("#summary").textContent();
    const rate = Number(/Live: ([\d.]+) results\/s/.exec(summary)?.[1]);
    assert.ok(rate > 0, `the achieved rate is shown: ${summary}`);
    // The frame on the canvas is the camera's, not a blank one.
    const spread = await page.evaluate(() => {
      const c = document.getElementById("view");
      const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      let lo = 255, hi = 0;
      for (let i = 0; i < d.length; i += 4) (lo = Math.min(lo, d[i])), (hi = Math.max(hi, d[i]));
      return hi - lo;
    });
    assert.ok(spread > 50, `the live frame is drawn (red spread ${spread})`);
    // Right / Wrong act on an uploaded image's answer, not on the stream's.
    assert.equal(await page.getByRole("button", { name: /Right/ }).isVisible(), false);
    await page.getByRole("button", { name: "Capture this answer" }).click();
    await page.waitForFunction(() => window.zsgDemo.live.captured.length === 1, null, { timeout: 20000 });
    await page.waitForFunction((n) => window.zsgDemo.captures === n + 1, before, { timeout: 10000 });
    const id = await page.evaluate(() => window.zsgDemo.live.captured[0]);
    const sample = await (await fetch(`${base}/captures/${id}`)).json();
    assert.equal(sample.query, "the mug");
    assert.deepEqual([sample.width, sample.height], [640, 480], "the camera's frame was stored");
    assert.equal(sample.boxes.length, 1);
    assert.match(await page.locator("#live-status").textContent(), new RegExp(`Captured frame \\d+ as ${id}`));
    await page.screenshot({ path: `${artifacts}/live.png` });
    await page.getByRole("button", { name: "Stop live" }).click();
    assert.deepEqual(errors, []);
  } finally {
    await cam.close();
  }
});
