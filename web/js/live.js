// The live feed: streams /robots/{robot}/status and /robots/{robot}/forwarder, and fills a sample
// buffer with every sample of the current run (the status carries the latest one; samples the
// stream skipped are fetched from runs/{run}/samples with `orderBy="$key"` queries).
import { robotPath } from "./protocol_flags.js";
import { getJson, isKey, Subscription } from "./rtdb.js";
import { changeTime } from "./linkstate.js";
import { cleanSample, SampleBuffer, sampleKey } from "./samples.js";

const PAGE = 1000; // samples per catch-up query
const BACKFILL = 3000; // samples fetched when a run is first seen
const RETRY_MS = 500; // the writer may store samples after the status: look again shortly
const MAX_RETRIES = 6;

export class LiveFeed {
  /** onChange(feed, what) is called with what = "status" | "forwarder" | "samples" | "connection" | "error". */
  constructor(settings, onChange) {
    this.settings = settings;
    this.onChange = onChange;
    this.buffer = new SampleBuffer({ windowS: settings.window, maxCount: 20000 });
    this.status = null; // the latest raw status object (or null)
    this.sample = null; // its cleaned sample
    this.forwarder = null;
    this.forwarderChangeMs = null; // browser time of the forwarder node's last change (its heartbeat)
    this.connection = "connecting";
    this.detail = "";
    this.lastChangeMs = null;
    this.run = null;
    this.synced = -1; // highest sample index fetched from runs/{run}/samples
    this.busy = false;
    this.again = false;
    this.retries = 0;
    this.retryTimer = null;
    this.error = "";
    this.subs = [
      new Subscription(settings, robotPath(settings.robot, "status"), {
        onValue: (tree, { initial }) => this._onStatus(tree, initial),
        onState: (state, detail) => this._onConnection(state, detail),
      }),
      new Subscription(settings, robotPath(settings.robot, "forwarder"), {
        onValue: (tree, { initial }) => {
          this.forwarder = tree && typeof tree === "object" ? tree : null;
          // the first snapshot may be old (a stopped forwarder): only a change proves it is alive
          if (!initial) this.forwarderChangeMs = Date.now();
          this.onChange(this, "forwarder");
        },
      }),
    ];
  }

  start() {
    this.subs.forEach((s) => s.start());
    return this;
  }

  stop() {
    clearTimeout(this.retryTimer);
    this.subs.forEach((s) => s.stop());
  }

  /** The token changed (sign-in, refresh): the streams reopen with it before the old one expires. */
  renew() {
    this.subs.forEach((s) => s.reopen());
  }

  get hasData() {
    return this.sample !== null;
  }

  _onConnection(state, detail) {
    this.connection = state;
    this.detail = detail;
    this.onChange(this, "connection");
  }

  _onStatus(tree, initial) {
    const now = Date.now();
    const { sample } = cleanSample(tree);
    const prev = this.status;
    this.status = tree && typeof tree === "object" ? tree : null;
    this.sample = sample;
    if (!sample) {
      if (this.status) this.buffer.rejected++;
      this.onChange(this, "status");
      return;
    }
    const changed =
      initial || !prev || prev.updated_ms !== tree.updated_ms || prev.i !== tree.i || prev.run !== tree.run;
    if (changed) {
      const t = changeTime({ initial, updatedMs: tree.updated_ms, nowMs: now });
      if (t !== null || initial) this.lastChangeMs = t;
    }
    const run = typeof tree.run === "string" && isKey(tree.run) ? tree.run : null; // used in query paths
    if (run !== this.run) {
      this.run = run;
      this.buffer.clear();
      this.synced = -1;
    }
    this.buffer.addRaw([tree]);
    if (this.synced >= 0 && sample.i === this.synced + 1 && !this.busy) this.synced = sample.i; // nothing skipped
    this.onChange(this, "status");
    if (this.run && sample.i > this.synced) {
      this.retries = 0;
      this._catchUp();
    }
  }

  async _catchUp() {
    if (this.busy) {
      this.again = true;
      return;
    }
    this.busy = true;
    this.again = false;
    const run = this.run;
    try {
      for (;;) {
        const params = this.synced < 0
          ? { orderBy: '"$key"', limitToLast: BACKFILL }
          : { orderBy: '"$key"', startAt: `"${sampleKey(this.synced + 1)}"`, limitToFirst: PAGE };
        const data = await getJson(this.settings, robotPath(this.settings.robot, "samples", run), params);
        if (run !== this.run) return;
        const entries = data && typeof data === "object" ? Object.entries(data) : [];
        for (const [key] of entries) {
          const i = Number(key);
          if (Number.isInteger(i) && i > this.synced) this.synced = i;
        }
        if (this.buffer.addRaw(entries.map(([, v]) => v))) this.onChange(this, "samples");
        this.error = "";
        if (this.synced < 0 || entries.length < PAGE) break;
      }
    } catch (err) {
      this.error = `sample query failed: ${err.message}`;
      this.onChange(this, "error");
    } finally {
      this.busy = false;
    }
    const latest = this.sample ? this.sample.i : -1;
    if (this.again) {
      this._catchUp();
    } else if (run === this.run && latest > this.synced && this.retries < MAX_RETRIES) {
      this.retries++;
      clearTimeout(this.retryTimer);
      this.retryTimer = setTimeout(() => this._catchUp(), RETRY_MS);
    }
  }
}
