// Drives the therapist's console in Debian's headless Chromium (playwright-core, no browser
// download): the multi-process test (tests/console.rs) starts the services and `bws console`,
// runs this with BWS_URL (the console's origin), BWS_UNIT, BWS_USER, BWS_PASSWORD and
// BWS_SHOT (where to save a screenshot), and reads the lines it prints: one JSON object per
// step, {"step": ..., ...}. It waits on the page's own text, never on bare sleeps, and exits
// non-zero with the step that failed.
import { chromium } from "playwright-core";
import { mkdtempSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const URL = process.env.BWS_URL, UNIT = process.env.BWS_UNIT;
const USER = process.env.BWS_USER, PASSWORD = process.env.BWS_PASSWORD;
const say = (o) => console.log(JSON.stringify(o));
const args = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
  "--disable-component-update", "--disable-sync", "--no-first-run"];

async function browser() {
  const dir = mkdtempSync(join(tmpdir(), "bws-chromium-"));
  return chromium.launchPersistentContext(dir, {
    executablePath: process.env.BWS_CHROMIUM || "/usr/bin/chromium",
    headless: true, args, viewport: { width: 1280, height: 800 } });
}

async function login(ctx, password) {
  const page = ctx.pages()[0] || await ctx.newPage();
  await page.goto(`${URL}/unit/${UNIT}/`);
  await page.fill("input[name=name]", USER);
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

const step = process.argv[2] || "session";
const ctx = await browser();
try {
  if (step === "wrong-password") {
    const page = await login(ctx, "not the password");
    await until("refusal shown", async () => (await page.content()).includes("wrong name or password"));
    say({ step, refused: true, url: page.url() });
  } else if (step === "session") {
    const page = await login(ctx, PASSWORD);
    await until("status", async () => (await text(page, "state")) !== "–");
    say({ step: "logged-in", state: await text(page, "state") });
    await page.fill("#in_mass", "75");
    await page.click("#b_mass");
    await until("mass", async () => (await text(page, "mass")).startsWith("75"));
    await page.fill("#in_pct", "20");
    await page.click("#b_pct");
    await until("target", async () => (await text(page, "target")).startsWith("147"));
    await page.click("#b_start");
    await until("supporting", async () => (await text(page, "state")) === "supporting", 30000);
    await until("force at the target", async () => {
      const f = parseFloat(await text(page, "force"));
      return Math.abs(f - 147) < 3;
    });
    say({ step: "supporting", force: await text(page, "force"), target: await text(page, "target") });
    await page.screenshot({ path: process.env.BWS_SHOT, fullPage: true });
    // The e-stop: the click's wall-clock time, for the test to compare with the loop.
    const t = Date.now();
    await page.click("#estop");
    say({ step: "estop-clicked", unix_ms: t });
    await until("estop state", async () => (await text(page, "state")) === "emergency stop");
    say({ step: "estop-shown", banner: await text(page, "banner") });
    // Wait for the test to restart the supervisor: the page must say the connection is lost,
    // keep the e-stop enabled, and come back without sending anything.
    say({ step: "ready-for-restart" });
    await until("connection lost", async () => page.evaluate(() => document.body.classList.contains("lost")), 30000);
    const estopEnabled = await page.locator("#estop").isEnabled();
    say({ step: "lost", estop_enabled: estopEnabled, lost_text: await text(page, "lost") });
    await until("back", async () => !(await page.evaluate(() => document.body.classList.contains("lost"))), 60000);
    say({ step: "back", state: await text(page, "state") });
  } else {
    throw new Error("unknown step " + step);
  }
} catch (e) {
  say({ step, error: String(e) });
  process.exitCode = 1;
} finally {
  await ctx.close();
}
