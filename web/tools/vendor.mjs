// Copies the chart library's built file and licence from node_modules into vendor/, so that the
// page runs from any plain static server without a build step.
//   npm run vendor         write vendor/
//   npm run vendor:check   exit 1 when vendor/ differs from the locked npm package
import { readFileSync, writeFileSync, existsSync, mkdirSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const web = join(dirname(fileURLToPath(import.meta.url)), "..");
const pkgDir = join(web, "node_modules", "chart.js");

// [source in the npm package, file in vendor/]
const FILES = [
  ["dist/chart.umd.min.js", "chart.umd.min.js"],
  ["LICENSE.md", "chart.js.LICENSE.md"],
];

// The source map is not vendored: drop its reference so no browser asks for it.
const stripMap = (text) => text.replace(/\n\/\/# sourceMappingURL=\S+\s*$/, "\n");

function expected() {
  if (!existsSync(pkgDir)) {
    console.error("node_modules/chart.js is missing: run `npm ci` in web/ first");
    process.exit(2);
  }
  const version = JSON.parse(readFileSync(join(pkgDir, "package.json"), "utf8")).version;
  const out = new Map();
  for (const [src, dst] of FILES) {
    out.set(dst, stripMap(readFileSync(join(pkgDir, src), "utf8")));
  }
  out.set("VERSIONS", `chart.js ${version} (MIT), from npm, see chart.js.LICENSE.md\n`);
  return out;
}

const check = process.argv.includes("--check");
const vendorDir = join(web, "vendor");
let stale = [];
for (const [name, text] of expected()) {
  const path = join(vendorDir, name);
  const have = existsSync(path) ? readFileSync(path, "utf8") : null;
  if (have === text) continue;
  if (check) {
    stale.push(name);
  } else {
    mkdirSync(vendorDir, { recursive: true });
    writeFileSync(path, text);
    console.log(`wrote vendor/${name}`);
  }
}
if (check && stale.length) {
  console.error(`vendor/ is stale (${stale.join(", ")}): run \`npm run vendor\` in web/`);
  process.exit(1);
}
