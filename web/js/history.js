// History of past runs: /robots/{robot}/runs/{run}/meta and .../samples, read page by page with
// `orderBy="$key"` + `startAt` + `limitToFirst` queries.
import { robotPath } from "./protocol_flags.js";
import { getJson } from "./rtdb.js";
import { rms, SampleBuffer, sampleKey } from "./samples.js";

const PAGE = 2000;
const MAX_SAMPLES = 500000;

/** Run ids of a robot, newest first (run ids sort by their UTC start time). */
export async function listRuns(settings) {
  const runs = await getJson(settings, robotPath(settings.robot, "runs"), { shallow: "true" });
  return runs && typeof runs === "object" ? Object.keys(runs).sort().reverse() : [];
}

/** Loads one run into an unbounded SampleBuffer; onProgress(count) after each page. */
export async function loadRun(settings, run, onProgress = () => {}) {
  const meta = await getJson(settings, robotPath(settings.robot, "meta", run));
  const buffer = new SampleBuffer();
  let next = 0;
  while (buffer.length < MAX_SAMPLES) {
    const data = await getJson(settings, robotPath(settings.robot, "samples", run), {
      orderBy: '"$key"',
      startAt: `"${sampleKey(next)}"`,
      limitToFirst: PAGE,
    });
    const entries = data && typeof data === "object" ? Object.entries(data) : [];
    buffer.addRaw(entries.map(([, v]) => v));
    for (const [key] of entries) next = Math.max(next, Number(key) + 1);
    onProgress(buffer.length);
    if (entries.length < PAGE || !Number.isFinite(next)) break;
  }
  return { meta: meta && typeof meta === "object" ? meta : {}, buffer };
}

/** One-line summary of a loaded run: count, duration, RMS tracking errors. */
export function summary(buffer) {
  const items = buffer.items;
  if (!items.length) return "no samples";
  const duration = items[items.length - 1].t - items[0].t;
  const f = (x, unit) => (Number.isFinite(x) ? `${x.toFixed(3)} ${unit}` : "–");
  return (
    `${items.length} samples over ${duration.toFixed(1)} s · RMS position error ${f(rms(items, "e_pos"), "m")}` +
    ` · RMS e_v ${f(rms(items, "e_v"), "m/s")} · RMS e_ω ${f(rms(items, "e_omega"), "rad/s")}` +
    (buffer.rejected ? ` · ${buffer.rejected} rejected` : "")
  );
}
