// Drives iard's web console in headless Debian Chromium (playwright-core, never a
// downloaded browser) as a person would: clicks, selects, types; reads what the page
// shows (its DOM and window.iarStats) and prints one JSON line for the Rust test
// (tests/consoles/web.rs) to check against the daemon read over gRPC.
//
//   node web_console.mjs <scenario> <url> <outdir> [args…]
//
// Scenarios: load, zupt, jog <step_in>, standard, experiment <scheme> <runs>,
// refusal <position_in>, token <token>, costs <browsers> <seconds>.
// Screenshots go to <outdir>/<scenario>*.png.
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { createRequire } from "node:module";

const modules = process.env.IAR_CLIENTS_NODE_MODULES || path.join(path.dirname(new URL(import.meta.url).pathname), "node_modules");
const require = createRequire(path.join(modules, "noop.js"));
const { chromium } = require("playwright-core");

const [scenario, url, outdir, ...args] = process.argv.slice(2);
if (!scenario || !url || !outdir) {
  console.error("usage: node web_console.mjs <scenario> <url> <outdir> [args…]");
  process.exit(2);
}
fs.mkdirSync(outdir, { recursive: true });

const CHROMIUM_ARGS = [
  "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
  "--disable-background-networking", "--disable-component-update", "--disable-sync",
];
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// One browser process with its own new, empty user data directory.
async function launch() {
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), "iar-chromium-"));
  const ctx = await chromium.launchPersistentContext(dir, {
    executablePath: process.env.IAR_CHROMIUM || "/usr/bin/chromium",
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1280, height: 800 },
  });
  return { ctx, close: async () => { await ctx.close(); fs.rmSync(dir, { recursive: true, force: true }); } };
}

// Opens the console; collects console errors and failed requests; waits for the
// first drawn frames.
async function open(ctx) {
  const page = ctx.pages()[0] || (await ctx.newPage());
  const errors = [];
  const failed = [];
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(String(e)));
  page.on("requestfailed", (r) => {
    // A download the test does not read is aborted by the browser, not failed.
    failed.push(`${r.url()} ${r.failure() ? r.failure().errorText : ""}`);
  });
  page.on("response", (r) => { if (r.status() >= 400) failed.push(`${r.url()} ${r.status()}`); });
  await page.goto(url, { waitUntil: "load" });
  await page.waitForFunction(() => window.iarStats && window.iarStats.frames >= 3 && window.iarStats.latest, null, { timeout: 60000 });
  return { page, errors, failed };
}

const stats = (page) => page.evaluate(() => JSON.parse(JSON.stringify(window.iarStats)));

// Clicks `selector` and waits for the reply of `rpc` to be shown; returns it.
async function clickForReply(page, selector, rpc, timeout = 120000) {
  const before = await page.evaluate(() => window.iarStats.replies);
  await page.click(selector);
  await page.waitForFunction(([n, want]) => {
    const s = window.iarStats;
    return s.replies > n && s.last_reply && s.last_reply.rpc === want;
  }, [before, rpc], { timeout });
  return page.evaluate(() => {
    const el = document.getElementById("last-reply");
    return { ...window.iarStats.last_reply, class: el.className };
  });
}

const shot = (page, name, fullPage = true) => page.screenshot({ path: path.join(outdir, `${name}.png`), fullPage });
const text = (page, id) => page.evaluate((i) => document.getElementById(i).textContent, id);
const out = (v) => process.stdout.write(`${JSON.stringify(v)}\n`);

async function single(fn) {
  const b = await launch();
  try {
    const o = await open(b.ctx);
    const v = await fn(o.page);
    out({ ...v, errors: o.errors, failed: o.failed });
  } finally {
    await b.close();
  }
}

const scenarios = {
  async load() {
    await single(async (page) => {
      const first = await stats(page);
      await sleep(2000);
      const second = await stats(page);
      const shown = {
        pos: await text(page, "ro-pos"), enc: await text(page, "ro-enc"), err: await text(page, "ro-err"),
        sigma: await text(page, "ro-sigma"), t: await text(page, "ro-t"), state: await text(page, "motion-state"),
        health: await text(page, "st-health"),
      };
      await page.selectOption("#window-s", "60");
      await sleep(500);
      const wide = await stats(page);
      await shot(page, "load");
      return { first, second, shown, wide_window_s: wide.window_s, wide_points: wide.plot_points };
    });
  },
  async zupt() {
    await single(async (page) => {
      const reply = await clickForReply(page, "#btn-zupt", "PositionService/Zupt");
      await shot(page, "zupt");
      return { reply };
    });
  },
  async jog() {
    const step = args[0] || "0.5";
    await single(async (page) => {
      await page.selectOption("#jog-step", step);
      const reply = await clickForReply(page, "#btn-jog-plus", "TableService/MoveIncremental");
      await sleep(600); // the table monitor's next read
      const table = await text(page, "st-table");
      await shot(page, "jog");
      return { reply, table };
    });
  },
  async standard() {
    await single(async (page) => {
      const reply = await clickForReply(page, "#btn-standard", "TableService/Contour");
      await sleep(1000);
      await shot(page, "standard");
      return { reply, table: await text(page, "st-table") };
    });
  },
  async experiment() {
    const [scheme = "2", runs = "3", attempts = "3"] = args;
    await single(async (page) => {
      await page.selectOption("#exp-scheme", scheme);
      await page.fill("#exp-runs", runs);
      await page.selectOption("#exp-mode", "1");
      // A live set fails when the machine makes the DAS lose more samples than can be
      // bridged; a person would start it again: up to `attempts` sets, each shown.
      const tries = [];
      let reply = null;
      for (let i = 0; i < Number(attempts); i++) {
        const before = await page.evaluate(() => window.iarStats.replies);
        await page.click("#exp-start");
        const done = (n) => {
          const s = window.iarStats;
          return s.replies > n && s.last_reply && s.last_reply.rpc === "ExperimentService/StartExperiment";
        };
        await page.waitForFunction((n) => {
          const s = window.iarStats;
          const r = s.replies > n && s.last_reply && s.last_reply.rpc === "ExperimentService/StartExperiment";
          return r || (s.exp && s.exp.status === "running" && s.exp.runs.length >= 1);
        }, before, { timeout: 1200000 });
        if (!(await page.evaluate(done, before))) {
          await shot(page, "experiment-running");
          await page.waitForFunction(done, before, { timeout: 1200000 });
        }
        reply = await page.evaluate(() => window.iarStats.last_reply);
        // The set's end as stored (the `ended` event), then the stored sets' refresh.
        await page.waitForFunction(() => window.iarStats.exp && window.iarStats.exp.status !== "running", null, { timeout: 20000 }).catch(() => {});
        await sleep(1500);
        const s = await stats(page);
        tries.push({ set_id: s.exp && s.exp.set_id, status: s.exp && s.exp.status, ok: reply.ok, code: reply.code, message: reply.ok ? null : reply.message });
        if (reply.ok) break;
        await shot(page, `experiment-failed-${i + 1}`);
      }
      const s = await stats(page);
      const rows = await page.$$eval("#exp-runs-table tbody tr", (trs) => trs.map((tr) => Array.from(tr.cells).map((c) => c.textContent)));
      const sets = await page.$$eval("#sets-table tbody tr", (trs) => trs.map((tr) => ({
        id: tr.dataset.set, cells: Array.from(tr.cells).map((c) => c.textContent),
        links: Array.from(tr.querySelectorAll("a")).map((a) => a.getAttribute("href")),
      })));
      const summary = await text(page, "exp-summary");
      const progress = await page.evaluate(() => ({ value: document.getElementById("exp-progress").value, max: document.getElementById("exp-progress").max }));
      await shot(page, "experiment");
      // The README's picture: after the set, a standard move from 1 in (three in a
      // row from where a set ends would leave the soft travel), the viewport only.
      await page.fill("#move-abs-in", "1");
      const to1 = await clickForReply(page, "#btn-move-abs", "TableService/MoveAbsolute");
      await sleep(1000);
      const std = await clickForReply(page, "#btn-standard", "TableService/Contour");
      await sleep(1500);
      await page.evaluate(() => window.scrollTo(0, 0));
      await shot(page, "docs", false);
      // A download through the page's own link (the CSV export).
      const mine = sets.find((x) => Number(x.id) === (s.exp && s.exp.set_id));
      const link = mine ? mine.links.find((l) => l.includes("format=csv")) : null;
      let csv = null;
      if (link) {
        const r = await page.evaluate(async (l) => { const x = await fetch(l); return { status: x.status, body: await x.text(), disposition: x.headers.get("content-disposition") }; }, link);
        csv = { status: r.status, lines: r.body.split("\n").length, disposition: r.disposition };
      }
      return { reply, tries, exp: s.exp, hist: s.hist, rows, sets, summary, progress, to1, standard: std, csv };
    });
  },
  async refusal() {
    const position = args[0];
    await single(async (page) => {
      await page.fill("#move-abs-in", position);
      const reply = await clickForReply(page, "#btn-move-abs", "TableService/MoveAbsolute");
      const log = await page.$$eval("#log li.refused", (lis) => lis.map((l) => l.textContent));
      const color = await page.evaluate(() => getComputedStyle(document.getElementById("last-reply")).color);
      await shot(page, "refusal");
      return { reply, log, color };
    });
  },
  async token() {
    const token = args[0];
    await single(async (page) => {
      const start = await stats(page);
      const formVisible = await page.isVisible("#auth-form");
      const refused = await clickForReply(page, "#btn-zupt", "PositionService/Zupt");
      await shot(page, "token-refused");
      await page.fill("#token", token);
      await page.click("#token-send");
      await page.waitForFunction(() => window.iarStats.operator === true, null, { timeout: 10000 });
      const accepted = await clickForReply(page, "#btn-zupt", "PositionService/Zupt");
      const stored = await page.evaluate(() => sessionStorage.getItem("iar.token") !== null);
      // Reloaded, the page uses the kept token by itself.
      await page.reload();
      await page.waitForFunction(() => window.iarStats && window.iarStats.frames >= 3 && window.iarStats.operator === true, null, { timeout: 30000 });
      await shot(page, "token-ok");
      return { operator_at_start: start.operator, form_visible: formVisible, refused, accepted, stored };
    });
  },
  async costs() {
    const n = Number(args[0] || 5);
    const seconds = Number(args[1] || 30);
    const browsers = [];
    try {
      for (let i = 0; i < n; i++) browsers.push(await launch());
      const pages = [];
      for (const b of browsers) pages.push(await open(b.ctx));
      const s0 = await Promise.all(pages.map((p) => stats(p.page)));
      const t0 = Date.now();
      out({ ready: true });
      await sleep(seconds * 1000);
      const s1 = await Promise.all(pages.map((p) => stats(p.page)));
      const dt = (Date.now() - t0) / 1000;
      await shot(pages[0].page, "costs");
      out({
        pages: s1.map((s, i) => ({
          fps: s.fps, frames: s.frames - s0[i].frames, frames_per_s: (s.frames - s0[i].frames) / dt,
          bins_per_s: (s.bins_received - s0[i].bins_received) / dt,
        })),
        errors: pages.flatMap((p) => p.errors), failed: pages.flatMap((p) => p.failed), seconds: dt,
      });
    } finally {
      for (const b of browsers) await b.close();
    }
  },
};

const run = scenarios[scenario];
if (!run) {
  console.error(`unknown scenario "${scenario}": one of ${Object.keys(scenarios).join(", ")}`);
  process.exit(2);
}
run().catch((e) => {
  console.error(e && e.stack ? e.stack : String(e));
  process.exit(1);
});
