"""The page's Content-Security-Policy in headless Chromium: the page works under it end to end (live
data, charts, a clean console), and what it forbids is really refused: an inline script, an inline
event handler, eval, and fetch / EventSource to an origin it does not list (a server there that
would answer gets no request). Static hosting (the meta tag of web/index.html) and `clmr sil`'s page
server (the same policy as a header, connect-src narrowed to its one database)."""

from __future__ import annotations

import functools
import re
import threading
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import firebase_admin
import pytest
from web_browser import console, errors, redacted
from web_helpers import data_state, open_page, page_url, text
from web_writer import Writer, local_app

from sim.rtdb import start as start_rtdb
from sim.sil import PAGE_CSP, WEB_DIR, page_csp, page_server
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.timeout(90)]


# ---- the policy as written ------------------------------------------------------------------------

def _directives(policy: str) -> dict[str, list[str]]:
    out = {}
    for part in policy.split(";"):
        if part.strip():
            name, *sources = part.split()
            out[name] = sources
    return out


def _meta_policy() -> str:
    html = (Path(WEB_DIR) / "index.html").read_text(encoding="utf-8")
    match = re.search(r'<meta http-equiv="Content-Security-Policy" content="([^"]+)">', html)
    assert match, "web/index.html has no Content-Security-Policy meta tag"
    head = html[:html.index("<script")]
    assert match.start() < len(head), "the policy must come before the first script"
    return match.group(1)


def test_the_meta_tag_and_the_sil_header_are_one_policy():
    meta, header = _directives(_meta_policy()), _directives(page_csp("http://127.0.0.1:9000"))
    assert meta["default-src"] == ["'none'"] and meta["script-src"] == ["'self'"]   # no inline, no eval
    assert not [s for d in meta.values() for s in d if s in ("'unsafe-inline'", "'unsafe-eval'", "*")]
    assert header.pop("frame-ancestors") == ["'none'"]          # a header may say it; a meta tag may not
    assert header.pop("connect-src") == ["http://127.0.0.1:9000"]
    connect = meta.pop("connect-src")
    assert meta == header                                        # everything but connect-src is shared
    assert connect == ["http://127.0.0.1:*", "http://localhost:*", "https://*.firebaseio.com",
                       "https://*.firebasedatabase.app", "https://identitytoolkit.googleapis.com",
                       "https://securetoken.googleapis.com"]
    assert "connect-src 'none'" in page_csp(None) and PAGE_CSP.count("{connect}") == 1


# ---- in the browser -------------------------------------------------------------------------------

class _Trap(BaseHTTPRequestHandler):
    """A server that would answer any origin (CORS *): a request reaching it was not blocked."""

    def do_GET(self) -> None:  # noqa: N802
        self.server.hits.append(self.path)
        body = b"{}"
        self.send_response(200)
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


@contextmanager
def _trap(host: str) -> Iterator[tuple[str, list]]:
    server = ThreadingHTTPServer((host, 0), _Trap)
    server.daemon_threads = True
    server.hits = []
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    try:
        yield f"http://{host}:{server.server_address[1]}", server.hits
    finally:
        server.shutdown()
        server.server_close()


_RECORD = """
window.__violations = [];
document.addEventListener("securitypolicyviolation",
  (e) => window.__violations.push({directive: e.effectiveDirective, blocked: e.blockedURI}));
"""

# each way around the policy; what it reports back says whether it ran. Code run by WebDriver is
# exempt from the page's eval rule, so eval, Function and the connections are tried by a script of
# the page's own origin (allowed: script-src 'self'), the probe served beside the page.
_ATTEMPTS = """
const [other, done] = [arguments[0], arguments[arguments.length - 1]];
window.__other = other;
const inline = document.createElement("script");
inline.textContent = "window.__inline = 1;";
document.head.appendChild(inline);
const button = document.createElement("button");
button.setAttribute("onclick", "window.__handler = 1;");
document.body.appendChild(button);
button.click();
button.remove();
const probe = document.createElement("script");
probe.src = "probe.js";
document.head.appendChild(probe);
const wait = () => {
  if (!window.__probe || !window.__probe.fetch) return setTimeout(wait, 50);
  setTimeout(() => done(Object.assign({}, window.__probe, {
    ran: ["__inline", "__handler", "__eval", "__function"].filter((k) => k in window),
    violations: window.__violations,
  })), 500);
};
wait();
"""

PROBE = """// what the policy forbids, tried by a script of the page's own origin
const out = (window.__probe = {});
try { eval("window.__eval = 1"); out.eval = "ran"; } catch (e) { out.eval = e.name; }
try { new Function("window.__function = 1")(); out.function = "ran"; } catch (e) { out.function = e.name; }
const source = new EventSource(window.__other + "/stream.json");
source.onerror = () => source.close();
fetch(window.__other + "/robots.json")
  .then(() => { out.fetch = "answered"; }, (e) => { out.fetch = e.name; });
"""


def _with_probe(tmp_path: Path) -> Path:
    """web/ (linked, not copied) with the probe script beside index.html."""
    root = tmp_path / "web"
    root.mkdir()
    for name in ("index.html", "css", "js", "vendor"):
        (root / name).symlink_to(Path(WEB_DIR) / name)
    (root / "probe.js").write_text(PROBE, encoding="utf-8")
    return root


@contextmanager
def _static(root: Path) -> Iterator[str]:
    """A plain static server (no headers of its own: the meta tag is the policy)."""
    handler = functools.partial(_Quiet, directory=str(root))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


class _Quiet(SimpleHTTPRequestHandler):
    def log_message(self, *args: object) -> None:
        pass


def _attempt(driver, other: str) -> dict:
    driver.set_script_timeout(10)
    return driver.execute_async_script(_ATTEMPTS, other)


def _go_live(driver, db) -> None:
    """Samples written for 1.5 s: the page shows them (live state, charts drawn)."""
    app = local_app(db.database_url())
    try:
        Writer(app).run_for(1.5, 20.0)
    finally:
        firebase_admin.delete_app(app)
    wait_for(lambda: data_state(driver) in ("live", "stale") and int(text(driver, "chart-points")) > 0,
             10, "samples shown and drawn")


def _check_refused(result: dict, other: str, hits: list, entries: list[dict]) -> None:
    assert result["ran"] == [], result                                     # nothing of it executed
    assert result["eval"] == "EvalError" and result["function"] == "EvalError", result
    assert result["fetch"] == "TypeError", result                          # the fetch failed ...
    assert hits == [], hits                                                # ... before any request left
    seen = {(v["directive"], re.sub(r"(https?://[^/]+).*", r"\1", v["blocked"]))
            for v in result["violations"]}
    assert {("script-src-elem", "inline"), ("script-src-attr", "inline"), ("script-src", "eval"),
            ("connect-src", other)} <= seen, seen
    # the browser's log: every error a refusal of the policy (eval's is the EvalError above)
    severe = redacted(errors(entries))
    assert severe and all("Content Security Policy" in e["message"] for e in severe), severe
    for what in ("inline script", "inline event handler", f"Connecting to '{other}/robots.json'",
                 f"Connecting to '{other}/stream.json'"):
        assert any(what in e["message"] for e in severe), (what, severe)


def test_static_hosting_the_page_works_and_the_policy_refuses_the_rest(browser, tmp_path):
    driver = browser
    with _static(_with_probe(tmp_path)) as web, \
            start_rtdb(robots=["clmr-01"], cors_origins=[web.rstrip("/")], allow_owner=True) as db:
        console(driver)
        open_page(driver, page_url(web, db.url, db.reader_token))
        wait_for(lambda: data_state(driver) == "no-data", 10, "connected to the database")
        _go_live(driver, db)
        assert errors(console(driver)) == []                              # the page itself: no violation
        driver.execute_script(_RECORD)
        with _trap("127.0.0.2") as (other, hits):                         # an origin the meta tag omits
            result = _attempt(driver, other)
        _check_refused(result, other, hits, console(driver))
        assert other in text(driver, "banner")                            # the page names what it refused
        assert data_state(driver) in ("live", "stale") and text(driver, "conn-state") == "database: connected"


def test_the_sil_page_server_allows_only_its_own_database(browser, tmp_path):
    """`clmr sil`'s page server sends the policy with connect-src = its database: another port on
    127.0.0.1, which the meta tag's default allows, is refused."""
    server = page_server(str(_with_probe(tmp_path)))
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    web = f"http://127.0.0.1:{server.server_address[1]}/"
    try:
        with start_rtdb(robots=["clmr-01"], cors_origins=[web.rstrip("/")], allow_owner=True) as db:
            server.db_url = db.url
            with urllib.request.urlopen(web + "index.html", timeout=5) as resp:
                policy = resp.headers["Content-Security-Policy"]
                assert resp.headers["X-Content-Type-Options"] == "nosniff"
            assert policy == page_csp(db.url) and f"connect-src {db.url};" in policy
            driver = browser
            console(driver)
            open_page(driver, page_url(web, db.url, db.reader_token))
            wait_for(lambda: data_state(driver) == "no-data", 10, "connected to the database")
            _go_live(driver, db)
            assert errors(console(driver)) == []
            driver.execute_script(_RECORD)
            with _trap("127.0.0.1") as (other, hits):
                result = _attempt(driver, other)
            _check_refused(result, other, hits, console(driver))
    finally:
        server.shutdown()
        server.server_close()
