// The page's charts, drawn by Chart.js (vendored in ../vendor/). One description table, one builder.
/* global Chart */
import { tickLabel } from "./owner.js";

const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"];

/**
 * Time charts: id -> {title, unit, series: [[sample key, label, scale (default 1)], ...]}. Quantities as
 * the paper names them: tracking errors of w = (v, ω), torques T, adaptive gains K̂1, K̂2 (Eq. 33) and
 * ε̂ (Eq. 34); the duties the runtime commands (the samples' fractions in %).
 */
export const TIME_CHARTS = Object.freeze({
  errors: {
    title: "Tracking errors",
    unit: "m, m/s, rad/s",
    series: [["e_pos", "position |p − p_r| (m)"], ["e_v", "e_v (m/s)"], ["e_omega", "e_ω (rad/s)"]],
  },
  velocities: {
    title: "Velocities",
    unit: "m/s, rad/s",
    series: [["v", "v"], ["v_r", "v_r"], ["omega", "ω (steering rate)"], ["omega_r", "ω_r"]],
  },
  torques: {
    title: "Torques",
    unit: "N, N·m",  // the drive input is a force (errata.md), the steering one a torque
    series: [["torque_drive", "T drive (N)"], ["torque_steer", "T steer (N·m)"]],
  },
  duty: {
    title: "Duty",
    unit: "% of full PWM",  // the samples carry fractions: drawn x 100
    series: [["duty_drive", "drive duty", 100], ["duty_steer", "steering duty", 100]],
  },
  gains: {
    title: "Adaptive gains K̂1, K̂2 (Eq. 33)",
    unit: "",
    series: [["k1_v", "K̂1 v"], ["k1_omega", "K̂1 ω"], ["k2_v", "K̂2 v"], ["k2_omega", "K̂2 ω"]],
  },
  eps: {
    title: "Adaptive bound ε̂ (Eq. 34)",
    unit: "",
    series: [["eps_hat", "ε̂"]],
  },
  battery: {
    title: "Battery",
    unit: "V",
    series: [["battery_v", "battery (V)"]],
  },
  timing: {
    title: "Loop timing",
    unit: "µs",
    series: [["period_error_us", "period error"], ["compute_us", "compute time"]],
  },
});

const COMMON = {
  animation: false,
  parsing: false,
  normalized: true,
  responsive: true,
  maintainAspectRatio: false,
  spanGaps: false,
  elements: { point: { radius: 0 }, line: { borderWidth: 1.5, tension: 0 } },
  interaction: { mode: "nearest", intersect: false },
  plugins: {
    legend: { position: "bottom", labels: { boxWidth: 12, boxHeight: 2 } },
    tooltip: { enabled: true },
  },
};

// tick labels with the step's decimals: never Chart.js's "2.08420250000000000E-17" for a zero
const TICKS = { callback: tickLabel };

function dataset(label, i, extra = {}) {
  const color = PALETTE[i % PALETTE.length];
  return { label, data: [], borderColor: color, backgroundColor: color, ...extra };
}

function timeChart(canvas, spec) {
  return new Chart(canvas, {
    type: "line",
    data: { datasets: spec.series.map(([, label], i) => dataset(label, i)) },
    options: {
      ...COMMON,
      // long runs: draw min/max per pixel column instead of every sample (peaks are kept)
      plugins: { ...COMMON.plugins, decimation: { enabled: true, algorithm: "min-max" } },
      scales: {
        x: { type: "linear", title: { display: true, text: "t (s)" }, ticks: TICKS },
        y: { type: "linear", title: { display: Boolean(spec.unit), text: spec.unit }, ticks: TICKS },
      },
    },
  });
}

/**
 * Axis ranges that show all points with the same metres per pixel on both axes (a circle stays
 * round), centred on the data with a 5 % margin. Returns null when there is nothing to fit.
 */
export function equalBounds(points, width, height) {
  if (!points.length || !(width > 0) || !(height > 0)) return null;
  let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const p of points) {
    if (p.x < x0) x0 = p.x;
    if (p.x > x1) x1 = p.x;
    if (p.y < y0) y0 = p.y;
    if (p.y > y1) y1 = p.y;
  }
  const dx = Math.max(x1 - x0, 0.2) * 1.1; // at least 0.2 m across, plus the margin
  const dy = Math.max(y1 - y0, 0.2) * 1.1;
  const perPixel = Math.max(dx / width, dy / height);
  const cx = (x0 + x1) / 2;
  const cy = (y0 + y1) / 2;
  return {
    x: [cx - (perPixel * width) / 2, cx + (perPixel * width) / 2],
    y: [cy - (perPixel * height) / 2, cy + (perPixel * height) / 2],
  };
}

function xyChart(canvas) {
  return new Chart(canvas, {
    type: "scatter",
    data: {
      datasets: [
        dataset("reference (x_r, y_r)", 1, { showLine: true, borderDash: [6, 4] }),
        dataset("robot (x, y)", 0, { showLine: true }),
        dataset("now", 0, { pointRadius: 5, showLine: false }),
      ],
    },
    options: {
      ...COMMON,
      scales: {
        x: { type: "linear", title: { display: true, text: "x (m)" }, ticks: { ...TICKS, includeBounds: false } },
        y: { type: "linear", title: { display: true, text: "y (m)" }, ticks: { ...TICKS, includeBounds: false } },
      },
    },
  });
}

/**
 * All charts of one view. `render(buffer)` redraws from a SampleBuffer, at most once per animation
 * frame however often it is called.
 */
export class ChartSet {
  constructor(root) {
    this.xy = xyChart(root.querySelector('[data-chart="xy"]'));
    this.time = {};
    for (const [id, spec] of Object.entries(TIME_CHARTS)) {
      this.time[id] = { chart: timeChart(root.querySelector(`[data-chart="${id}"]`), spec), spec };
    }
    this.pending = null;
    this.drawnBuffer = null;
    this.drawnVersion = -1;
    this.points = 0;
  }

  render(buffer) {
    this.pending = buffer;
    if (this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = null;
      const b = this.pending;
      if (b && (b !== this.drawnBuffer || b.version !== this.drawnVersion)) this._draw(b);
    });
  }

  _fitXY(points) {
    const area = this.xy.chartArea;
    const scales = this.xy.options.scales;
    const b = area && equalBounds(points, area.right - area.left, area.bottom - area.top);
    [scales.x.min, scales.x.max] = b ? b.x : [undefined, undefined];
    [scales.y.min, scales.y.max] = b ? b.y : [undefined, undefined];
    this.xy.update("none");
  }

  _draw(buffer) {
    this.drawnBuffer = buffer;
    this.drawnVersion = buffer.version;
    const [ref, robot, now] = this.xy.data.datasets;
    ref.data = buffer.path("x_r", "y_r");
    robot.data = buffer.path("x", "y");
    now.data = robot.data.length ? [robot.data[robot.data.length - 1]] : [];
    this._fitXY([...ref.data, ...robot.data]);
    for (const { chart, spec } of Object.values(this.time)) {
      spec.series.forEach(([key, , scale], i) => {
        chart.data.datasets[i].data = buffer.series(key, scale);
      });
      chart.update("none");
    }
    this.points = robot.data.length;
  }
}
