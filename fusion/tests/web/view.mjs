// Drives `mipslam view` in headless Chromium (Debian's /usr/bin/chromium, or $CHROMIUM):
// loads the page, shows keyframe K at its own resolution with the overlays off and saves the
// canvas pixels as OUT/keyframe.png; drags on the canvas (an orbit) and saves OUT/dragged.png; then
// times frames (sort + draw) at 960x540 and prints a JSON summary on stdout.
// Usage: node view.mjs URL OUT K [FRAMES]
import { writeFileSync } from "node:fs";
import { chromium } from "playwright-core";

const [url, out, k, frames = "20"] = process.argv.slice(2);
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"],
});
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 900 }, deviceScaleFactor: 1 });
  const logs = [];
  page.on("console", m => logs.push(m.text()));
  page.on("pageerror", e => logs.push("page error: " + e.message));
  await page.goto(url);
  await page.waitForFunction(() => document.body.dataset.ready || document.body.dataset.error, null, { timeout: 120000 });
  const error = await page.evaluate(() => document.body.dataset.error || null);
  if (error) throw new Error("viewer: " + error + "\n" + logs.join("\n"));
  const info = await page.evaluate(kf => {
    const v = window.viewer; v.overlays = false; v.setKeyframe(kf, 1);
    return { w: v.w, h: v.h, n: v.pk.n, float: v.float, keyframes: v.scene.cameras.length, camera: v.scene.cameras[kf] && v.scene.cameras[kf].name,
      renderer: (() => { const gl = v.gl, e = gl.getExtension("WEBGL_debug_renderer_info"); return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER); })() };
  }, Number(k));
  const canvas = page.locator("#view");
  // The canvas' own pixels (exactly its width x height), not a screenshot of the page region.
  const grab = async name => {
    const url = await page.evaluate(() => document.getElementById("view").toDataURL("image/png"));
    writeFileSync(`${out}/${name}`, Buffer.from(url.split(",")[1], "base64"));
  };
  await grab("keyframe.png");
  const box = await canvas.boundingBox();
  const cx = box.x + box.width / 2, cy = box.y + box.height / 2;
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  for (let i = 1; i <= 10; i++) await page.mouse.move(cx + 8 * i, cy + 3 * i);
  await page.mouse.up();
  await page.evaluate(() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r))));
  await grab("dragged.png");
  const timing = await page.evaluate(n => {
    const v = window.viewer; v.free(960, 540); v.setKeyframe(-1); v.overlays = true;
    v.benchmark(2);
    return { ms_per_frame: v.benchmark(n), ms_per_frame_moving: v.benchmark(n, 2), w: v.w, h: v.h, frames: n };
  }, Number(frames));
  console.log(JSON.stringify({ ...info, timing, logs }));
} finally {
  await browser.close();
}
