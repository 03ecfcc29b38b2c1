// Drives the therapist's console in Debian's headless Chromium (playwright-core, no browser
// download): the multi-process test (tests/console.rs) starts the services and `bws console`,
// runs this with BWS_URL (the console's origin), BWS_UNIT, BWS_USER, BWS_USER2 (a second
// therapist, in a second browser), BWS_PASSWORD and BWS_SHOT (where to save a screenshot), and
// reads the lines it prints: one JSON object per step, {"step": ..., ...}. Where the test has
// to act on the unit first (a fall, the patient standing up), the driver waits for a line on
// its stdin. It waits on the page's own text, never on bare sleeps, and exits non-zero with
// the step that failed.
//
// `bench` (tests/console_bench.rs): two browsers on the page; one clicks a command N times
// (BWS_CLICKS) and reports click → reply on the page; both report status → page update, the
// time the page's handler finished rendering a status whose force the benchmark's own Zenoh
// subscriber saw published (joined by the benchmark).
import { chromium } from "playwright-core";
import { mkdtempSync } from "node:fs";
import { createServer } from "node:http";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { createInterface } from "node:readline";

const URL = process.env.BWS_URL, UNIT = process.env.BWS_UNIT;
const USER = process.env.BWS_USER, USER2 = process.env.BWS_USER2;
const PASSWORD = process.env.BWS_PASSWORD;
const say = (o) => console.log(JSON.stringify(o));
const args = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
  "--disable-component-update", "--disable-sync", "--no-first-run"];

// Lines from the test on stdin, in order.
const lines = [], waiting = [];
createInterface({ input: process.stdin }).on("line", (l) => {
  const w = waiting.shift();
  if (w) w(l); else lines.push(l);
});
const fromTest = () => lines.length ? Promise.resolve(lines.shift()) : new Promise((ok) => waiting.push(ok));

// A 10" tablet in landscape, CSS pixels.
const TABLET = { width: 1280, height: 800 };

async function browser() {
  const dir = mkdtempSync(join(tmpdir(), "bws-chromium-"));
  return chromium.launchPersistentContext(dir, {
    executablePath: process.env.BWS_CHROMIUM || "/usr/bin/chromium",
    headless: true, args, viewport: TABLET, hasTouch: true,
    ignoreHTTPSErrors: false });
}

async function login(ctx, user, password) {
  const page = ctx.pages()[0] || await ctx.newPage();
  await page.goto(`${URL}/unit/${UNIT}/`);
  await page.fill("input[name=name]", user);
  await page.fill("input[name=password]", password);
  await page.click("button[type=submit]");
  return page;
}

const text = (page, id) => page.locator("#" + id).innerText();
async function until(what, f, ms = 20000) {
  const t0 = Date.now();
  for (;;) {
    if (await f()) return;
    if (Date.now() - t0 > ms) throw new Error("timed out: " + what);
    await new Promise((ok) => setTimeout(ok, 50));
  }
}
const replied = (page) => until("a reply", async () => /^(accepted|refused|not sent)/.test(await text(page, "reply")));
async function click(page, id) {
  await page.evaluate(() => { document.getElementById("reply").textContent = ""; });
  await page.click("#" + id);
  await replied(page);
  return text(page, "reply");
}
const lost = (page) => page.evaluate(() => document.body.classList.contains("lost"));

// What a tablet at arm's length needs, at `size`: nothing wider than the screen, every
// control at least 48 px square, the e-stop on screen and unobstructed, text >= 16 px.
async function layout(page, size) {
  await page.setViewportSize(size);
  const r = await page.evaluate(() => {
    const small = [];
    for (const el of document.querySelectorAll("button, input, a")) {
      const b = el.getBoundingClientRect();
      if (b.width < 48 || b.height < 48) small.push(`${el.id || el.textContent}: ${b.width}x${b.height}`);
    }
    const e = document.getElementById("estop").getBoundingClientRect();
    const top = document.elementFromPoint(e.x + e.width / 2, e.y + e.height / 2);
    const fonts = [...document.querySelectorAll("body *")].filter((el) => el.childNodes.length &&
      [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim()))
      .map((el) => parseFloat(getComputedStyle(el).fontSize));
    return {
      overflow_px: document.documentElement.scrollWidth - window.innerWidth,
      small, estop: { x: e.x, y: e.y, w: e.width, h: e.height },
      estop_on_screen: e.x >= 0 && e.y >= 0 && e.right <= window.innerWidth && e.bottom <= window.innerHeight,
      estop_on_top: top && top.id === "estop",
      min_font_px: Math.min(...fonts),
    };
  });
  await page.setViewportSize(TABLET);
  return { size, ...r };
}

// Another origin on the same host (same *site*: the SameSite=Strict cookie goes along): a page
// that posts a stop to the console with fetch (a "simple" request: no preflight) and with a
// plain HTML form, as a forged request would.
function attacker() {
  const server = createServer((req, res) => {
    res.setHeader("Content-Type", "text/html");
    if (req.url === "/fetch") {
      res.end(`<script>fetch(${JSON.stringify(URL + "/unit/" + UNIT + "/command")}, {method: "POST",
        mode: "no-cors", credentials: "include", headers: {"Content-Type": "text/plain"},
        body: JSON.stringify({command: "stop"})}).then(() => document.title = "sent",
        (e) => document.title = "failed " + e);</script>`);
    } else {
      res.end(`<form method="post" enctype="text/plain" action="${URL}/unit/${UNIT}/command">
        <input name='{"command":"stop","x":"' value='"}'></form><script>document.forms[0].submit()</script>`);
    }
  });
  return new Promise((ok) => server.listen(0, "127.0.0.1", () => ok(server)));
}

async function crossOrigin(ctx) {
  const server = await attacker();
  const origin = `http://127.0.0.1:${server.address().port}`;
  const page = await ctx.newPage();
  const seen = page.waitForResponse((r) => r.url().endsWith("/command"));
  await page.goto(origin + "/fetch");
  const fetched = await seen;
  const form = page.waitForResponse((r) => r.url().endsWith("/command"));
  await page.goto(origin + "/form");
  const posted = await form;
  await page.waitForLoadState();
  const formText = await page.locator("body").innerText();
  await page.close();
  server.close();
  return { origin, fetch_status: fetched.status(), form_status: posted.status(), form_text: formText };
}

async function session() {
  const a = await browser(), b = await browser();
  try {
    const pa = await login(a, USER, PASSWORD);
    const pb = await login(b, USER2, PASSWORD);
    for (const p of [pa, pb]) await until("status", async () => (await text(p, "state")) !== "–");
    say({ step: "logged-in", state: await text(pa, "state"), second: await text(pb, "user") });
    say({ step: "layout", landscape: await layout(pa, TABLET),
      portrait: await layout(pa, { width: 800, height: 1280 }) });
    await pa.fill("#in_mass", "75");
    say({ step: "mass", reply: await click(pa, "b_mass") });
    await until("mass", async () => (await text(pa, "mass")).startsWith("75"));
    await pa.fill("#in_pct", "30");
    await click(pa, "b_pct");
    await until("target", async () => (await text(pa, "target")).startsWith("221"));
    await click(pa, "b_start");
    await until("supporting", async () => (await text(pa, "state")) === "supporting", 30000);
    await until("force at the target", async () => Math.abs(parseFloat(await text(pa, "force")) - 220.6) < 3);
    // The second browser sees the same session.
    await until("the second browser supporting", async () => (await text(pb, "state")) === "supporting");
    say({ step: "supporting", force: await text(pa, "force"), target: await text(pa, "target"),
      limits: await text(pa, "limits"), pct: await text(pa, "target_pct"),
      second: { state: await text(pb, "state"), target: await text(pb, "target"), mass: await text(pb, "mass") } });
    await pa.screenshot({ path: process.env.BWS_SHOT, fullPage: true });
    // A forged request from another origin changes nothing.
    say({ step: "cross-origin", ...(await crossOrigin(a)), state: await text(pa, "state") });
    // A command from the second browser shows on the first.
    await pb.fill("#in_limit", "8");
    const r = await click(pb, "b_limit");
    await until("the new limit on the first page", async () => (await text(pa, "limit")) === "8 cm");
    say({ step: "shared-command", reply: r, first_limit: await text(pa, "limit") });
    // The fall (the test puts it on sim/patient): both pages show the banner.
    say({ step: "ready-for-fall" });
    for (const p of [pa, pb]) await until("fall banner", async () => (await text(p, "banner")).includes("fell"));
    say({ step: "fall-shown", banner: await text(pa, "banner"), falls: await text(pa, "falls"),
      second_banner: await text(pb, "banner"), state: await text(pa, "state") });
    // The test makes the patient stand; then lower (a little, until they carry themselves)
    // and resume from the page.
    await fromTest();
    const lowered = await click(pa, "b_lower");
    if (!lowered.startsWith("accepted")) throw new Error("lower: " + lowered);
    let refusals = [];
    await until("resume accepted", async () => {
      const rr = await click(pa, "b_resume");
      if (rr.startsWith("accepted")) return true;
      refusals.push(rr);
      await new Promise((ok) => setTimeout(ok, 500));
      return false;
    }, 60000);
    await until("supporting again", async () => (await text(pa, "state")) === "supporting", 30000);
    say({ step: "resumed", lowered, refusals: [...new Set(refusals)], banner: await text(pa, "banner"),
      falls: await text(pa, "falls") });
    // The e-stop: the click's wall-clock time, for the test to compare with the loop.
    const t = Date.now();
    await pa.click("#estop");
    say({ step: "estop-clicked", unix_ms: t });
    for (const p of [pa, pb]) await until("estop state", async () => (await text(p, "state")) === "emergency stop");
    say({ step: "estop-shown", banner: await text(pa, "banner"), second_banner: await text(pb, "banner") });
    // Wait for the test to restart the supervisor: the page must say the connection is lost,
    // keep the e-stop enabled, and come back without sending anything.
    say({ step: "ready-for-restart" });
    await until("connection lost", () => lost(pa), 30000);
    // (The second page runs its own 100 ms check.)
    await until("connection lost on the second page", () => lost(pb), 2000);
    const estopEnabled = await pa.locator("#estop").isEnabled();
    say({ step: "lost", estop_enabled: estopEnabled, lost_text: await text(pa, "lost"), second_lost: await lost(pb) });
    await until("back", async () => !(await lost(pa)) && !(await lost(pb)), 60000);
    say({ step: "back", state: await text(pa, "state") });
  } finally {
    await a.close();
    await b.close();
  }
}

// Percentiles of a list, ms.
function pct(xs, q) {
  const s = [...xs].sort((x, y) => x - y);
  return s.length ? s[Math.min(s.length - 1, Math.floor(q * s.length))] : null;
}

async function bench() {
  const clicks = parseInt(process.env.BWS_CLICKS || "200", 10);
  const ctxs = [await browser(), await browser()];
  try {
    const pages = [];
    for (const [i, c] of ctxs.entries()) {
      // Before the page's own script: every status the page's handler has rendered, with the
      // wall-clock time it finished (the benchmark's subscriber stamps the same statuses).
      await c.addInitScript(() => {
        window.__renders = [];
        const ES = window.EventSource;
        window.EventSource = function (u) {
          const es = new ES(u);
          // Added after the page's script has set its onmessage: runs after it.
          setTimeout(() => es.addEventListener("message", (m) => {
            const d = JSON.parse(m.data);
            if (d.status) window.__renders.push([Date.now(), d.status.force_n, d.status.state]);
          }), 0);
          return es;
        };
      });
      pages.push(await login(c, i ? USER2 : USER, PASSWORD));
    }
    for (const p of pages) await until("status", async () => (await text(p, "state")) !== "–");
    say({ step: "bench-ready" });
    await fromTest(); // the benchmark has a session supporting
    const p = pages[0];
    const lat = [];
    for (let i = 0; i < clicks; i++) {
      await p.fill("#in_limit", i % 2 ? "8" : "7");
      await p.evaluate(() => { document.getElementById("reply").textContent = ""; });
      // Timed in the page: from the click event to the reply on screen.
      lat.push(await p.evaluate(() => new Promise((ok) => {
        const r = document.getElementById("reply");
        const o = new MutationObserver(() => {
          if (/^(accepted|refused|not sent)/.test(r.textContent)) { o.disconnect(); ok(performance.now() - t0); }
        });
        o.observe(r, { childList: true, characterData: true, subtree: true });
        const t0 = performance.now();
        document.getElementById("b_limit").click();
      })));
    }
    const refused = (await text(p, "reply")).startsWith("refused");
    say({ step: "clicks", n: lat.length, p50_ms: pct(lat, 0.5), p99_ms: pct(lat, 0.99),
      max_ms: Math.max(...lat), last_refused: refused });
    const renders = [];
    for (const q of pages) renders.push(await q.evaluate(() => window.__renders));
    say({ step: "renders", renders });
  } finally {
    for (const c of ctxs) await c.close();
  }
}

const step = process.argv[2] || "session";
try {
  if (step === "wrong-password") {
    const ctx = await browser();
    try {
      const page = await login(ctx, USER, "not the password");
      await until("refusal shown", async () => (await page.content()).includes("wrong name or password"));
      say({ step, refused: true, url: page.url() });
    } finally { await ctx.close(); }
  } else if (step === "session") {
    await session();
  } else if (step === "bench") {
    await bench();
  } else {
    throw new Error("unknown step " + step);
  }
} catch (e) {
  say({ step, error: String(e) });
  process.exitCode = 1;
}
process.exit();
