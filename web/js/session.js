// Sign-in with email and password through Firebase Authentication's REST endpoints, and ID-token
// refresh before it expires. The same calls reach a real project (identitytoolkit / securetoken)
// and the local database `clmr rtdb`, which serves both at its own origin.
//
// Kept: the ID token in memory only; the refresh token in sessionStorage of this tab (a reload does
// not ask for the password again, closing the tab signs out). Never kept: the password (it is sent
// once, in the body of the sign-in request) and any database secret (the page asks for none).

const GOOGLE_AUTH = "https://identitytoolkit.googleapis.com";
const GOOGLE_TOKEN = "https://securetoken.googleapis.com";
const SESSION_KEY = "clmr-monitor-session";
const MAX_MARGIN_S = 300; // refresh five minutes before expiry (half the lifetime if that is shorter)
const RETRY_MS = 10000; // a failed refresh is retried this often while the token is still valid

/** True for a database on Firebase's own hosts (then the sign-in goes to Google's endpoints). */
export function isFirebaseHost(dbUrl) {
  try {
    const host = new URL(dbUrl).hostname;
    return host.endsWith(".firebaseio.com") || host.endsWith(".firebasedatabase.app");
  } catch {
    return false;
  }
}

/** {signIn, refresh} URLs (without the key) for the settings: `authUrl` if given, Google's for a
 *  Firebase database, else the database's own origin (`clmr rtdb`). */
export function endpoints(settings) {
  let auth = GOOGLE_AUTH;
  let token = GOOGLE_TOKEN;
  if (settings.authUrl) auth = token = settings.authUrl.replace(/\/+$/, "");
  else if (!isFirebaseHost(settings.db)) auth = token = new URL(settings.db).origin;
  return { signIn: `${auth}/v1/accounts:signInWithPassword`, refresh: `${token}/v1/token` };
}

/** Seconds before expiry at which to refresh a token that lives `lifetimeS`. */
export function refreshMargin(lifetimeS) {
  return Math.min(MAX_MARGIN_S, lifetimeS / 2);
}

/** Firebase's error text as a sentence a person understands. */
export function explain(message) {
  const text = String(message || "");
  if (/INVALID_LOGIN_CREDENTIALS|INVALID_PASSWORD|EMAIL_NOT_FOUND/.test(text)) return "wrong email or password";
  if (/USER_DISABLED/.test(text)) return "this account is disabled";
  if (/TOO_MANY_ATTEMPTS/.test(text)) return "too many attempts: wait a while";
  if (/API_KEY|API key/i.test(text)) return "the API key was refused";
  if (/TOKEN_EXPIRED|INVALID_REFRESH_TOKEN|USER_NOT_FOUND/.test(text)) return "the session ended: sign in again";
  return text || "refused";
}

export class AuthError extends Error {}

async function post(url, key, body, contentType) {
  let resp;
  try {
    resp = await fetch(`${url}?key=${encodeURIComponent(key)}`, {
      method: "POST", headers: { "Content-Type": contentType }, body, cache: "no-store",
    });
  } catch {
    throw new AuthError("sign-in service unreachable");
  }
  let reply = null;
  try {
    reply = await resp.json();
  } catch {
    /* not JSON: reported below */
  }
  if (!resp.ok || !reply) throw new AuthError(explain(reply && reply.error && reply.error.message) || `HTTP ${resp.status}`);
  return reply;
}

/**
 * One signed-in user. onToken(idToken) after every sign-in and refresh; onState(text) for the form.
 * `now` and `timers` are injectable for the unit tests.
 */
export class Session {
  constructor(settings, { storage, onToken = () => {}, onState = () => {}, now = Date.now, timers = globalThis } = {}) {
    this.settings = settings;
    this.storage = storage;
    this.onToken = onToken;
    this.onState = onState;
    this.now = now;
    this.timers = timers;
    this.idToken = "";
    this.refreshToken = "";
    this.email = "";
    this.expiresAt = 0; // ms
    this.refreshAt = 0; // ms
    this.refreshes = 0;
    this.timer = null;
  }

  get signedIn() {
    return Boolean(this.idToken) && this.now() < this.expiresAt;
  }

  async signIn(email, password) {
    const body = JSON.stringify({ email, password, returnSecureToken: true });
    const reply = await post(endpoints(this.settings).signIn, this.settings.apiKey, body, "application/json");
    this._take(reply.idToken, reply.refreshToken, reply.expiresIn, reply.email || email);
  }

  /** Resumes the session this tab kept (a reload); false when there is none or it is over. */
  async restore() {
    let kept = null;
    try {
      kept = JSON.parse(this.storage.getItem(SESSION_KEY) || "null");
    } catch {
      kept = null;
    }
    if (!kept || kept.db !== this.settings.db || typeof kept.refreshToken !== "string") return false;
    this.refreshToken = kept.refreshToken;
    this.email = String(kept.email || "");
    try {
      await this.refresh();
      return true;
    } catch {
      this.signOut();
      return false;
    }
  }

  async refresh() {
    const body = new URLSearchParams({ grant_type: "refresh_token", refresh_token: this.refreshToken }).toString();
    const reply = await post(endpoints(this.settings).refresh, this.settings.apiKey, body,
      "application/x-www-form-urlencoded");
    this.refreshes++;
    this._take(reply.id_token, reply.refresh_token, reply.expires_in, this.email);
  }

  signOut() {
    this.timers.clearTimeout(this.timer);
    this.idToken = this.refreshToken = "";
    this.expiresAt = this.refreshAt = 0;
    try {
      this.storage.removeItem(SESSION_KEY);
    } catch {
      /* storage disabled: nothing was kept */
    }
  }

  _take(idToken, refreshToken, expiresIn, email) {
    const lifetime = Number(expiresIn);
    if (typeof idToken !== "string" || !idToken || typeof refreshToken !== "string" || !(lifetime > 0)) {
      throw new AuthError("the sign-in service answered without a token");
    }
    const now = this.now();
    Object.assign(this, { idToken, refreshToken, email, expiresAt: now + lifetime * 1000 });
    this.refreshAt = this.expiresAt - refreshMargin(lifetime) * 1000;
    try {
      this.storage.setItem(SESSION_KEY, JSON.stringify({ db: this.settings.db, email, refreshToken }));
    } catch {
      /* storage disabled: the session lasts as long as the page */
    }
    this._schedule(this.refreshAt - now);
    this.onToken(idToken);
  }

  _schedule(delayMs) {
    this.timers.clearTimeout(this.timer);
    this.timer = this.timers.setTimeout(() => this._renew(), Math.max(0, delayMs));
  }

  async _renew() {
    try {
      await this.refresh();
      this.onState("");
    } catch (err) {
      if (this.now() + RETRY_MS < this.expiresAt) {
        this.onState(`token refresh failed (${err.message}); retrying`);
        this._schedule(RETRY_MS);
      } else {
        this.signOut();
        this.onState(`signed out: ${err.message}`);
      }
    }
  }
}
