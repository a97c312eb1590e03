// The page's side of a direct session, sans-I/O, as protocol/connection.py's
// ClientSession: packets in, events out, packets to send queued. Over a WebSocket
// every message is one packet (no length prefix: WebSocket frames its messages).
//
//   page                              daemon (serve --web)
//   HELLO {versions, nonce, peer}  ->
//                                  <- WELCOME {version, sid, nonce, auth, peer, index, udp}
//   AUTH {proof}                   ->  (with a key)
//                                  <- AUTH_OK {proof}
//                                  <- CALIBRATION (now if calibrated, again per epoch)
//   SUBSCRIBE {port, ext}          ->  frames follow on this WebSocket
//   STATUS_REQUEST                 ->  <- STATUS

import { connectionKey, handshakeProof, randomBytes, sameBytes } from "./auth.js";
import { ProtocolError } from "./errors.js";
import { decode, encode, EXTENSIONS, SESSION_VERSIONS } from "./packets.js";

export const PEER = "facecast web viewer 0.1.0";

// The subscription's port names nothing over a WebSocket (the frames come on the
// WebSocket itself), but the message keeps its one layout: the page sends 1.
export const WS_PORT = 1;

export class ClientSession {
  constructor(psk = null, nonce = randomBytes(16)) {
    this.psk = psk;
    this.nonce = nonce;
    this.phase = "start";
    this.welcome = null;
    this.ready = null;
    this.out = [];
  }

  takeOutgoing() {
    const out = this.out;
    this.out = [];
    return out;
  }

  start() {
    if (this.phase !== "start") return;
    this.out.push(encode({ type: "hello", versions: SESSION_VERSIONS, nonce: this.nonce, peer: PEER }));
    this.phase = "welcome";
  }

  subscribe(ext = EXTENSIONS) {
    return this._request({ type: "subscribe", port: WS_PORT, ext });
  }

  requestStatus() {
    return this._request({ type: "status_request" });
  }

  close(reason = "viewer closing") {
    if (this.phase !== "closed" && this.phase !== "start") this.out.push(encode({ type: "bye", reason }));
    this.phase = "closed";
  }

  _request(m) {
    if (this.phase !== "ready") return false;
    this.out.push(encode(m));
    return true;
  }

  /** One message from the daemon: a list of events ({kind: "ready" | "calibration" | "frame" | ...}). */
  receive(data) {
    if (this.phase === "closed") return [];
    if (this.phase === "ready" && data.length >= 3 && (data[2] === 0x01 || data[2] === 0x02)) {
      return [{ kind: data[2] === 0x01 ? "frame" : "calibration", data }];
    }
    let msg;
    try {
      msg = decode(data);
    } catch (e) {
      if (!(e instanceof ProtocolError)) throw e;
      if (this.phase === "ready") return [{ kind: "malformed", detail: e.message }];
      return [this._fail("bad_message", `the daemon sent a message that does not decode: ${e.message}`, true)];
    }
    if (this.phase === "ready") return this._onMessage(msg);
    if (msg.type === "error") return [this._refused(msg)];
    if (this.phase === "welcome") return this._onWelcome(msg);
    if (this.phase === "auth") return this._onAuthOk(msg);
    return [this._fail("unexpected", `the daemon sent ${msg.type} before HELLO was sent`, false)];
  }

  _onMessage(msg) {
    if (msg.type === "status") return [{ kind: "status", fields: msg.fields }];
    if (msg.type === "bye") {
      this.phase = "closed";
      return [{ kind: "bye", reason: msg.reason }];
    }
    if (msg.type === "error") return [{ kind: "error", code: msg.code, reason: msg.reason }];
    return [{ kind: "ignored", message: msg.type }];
  }

  _onWelcome(msg) {
    if (msg.type !== "welcome") {
      return [this._fail("unexpected", `the daemon answered HELLO with ${msg.type}, not WELCOME`, false)];
    }
    if (!SESSION_VERSIONS.includes(msg.version)) {
      return [this._fail("version_mismatch", `the daemon chose protocol version ${msg.version}; this page speaks ${SESSION_VERSIONS}`, false)];
    }
    this.welcome = msg;
    if (!msg.auth) {
      if (this.psk !== null) {
        return [this._fail("auth_unexpected", "this link carries a key but the daemon does not authenticate: open the link without #key=, or give the daemon --psk-file", false)];
      }
      return [this._established(null)];
    }
    if (this.psk === null) {
      return [this._fail("auth_required", "the daemon requires its pre-shared key: open the link with #key=... (tracker-server web-link prints it)", false)];
    }
    this.out.push(encode({ type: "auth", proof: this._proof("client") }));
    this.phase = "auth";
    return [];
  }

  _onAuthOk(msg) {
    const w = this.welcome;
    if (msg.type !== "auth_ok" || !sameBytes(this._proof("server"), msg.proof)) {
      return [this._fail("bad_proof", "the daemon's proof of the key is wrong: it does not hold this key (wrong #key=, or not our daemon)", false)];
    }
    return [this._established(connectionKey(this.psk, w.sessionId, this.nonce, w.nonce))];
  }

  _proof(role) {
    const w = this.welcome;
    return handshakeProof(this.psk, role, this.nonce, w.nonce, w.sessionId, w.firstIndex, w.udpPort);
  }

  _established(key) {
    const w = this.welcome;
    this.phase = "ready";
    this.ready = { kind: "ready", version: w.version, sessionId: w.sessionId, frameKey: key, firstIndex: Number(w.firstIndex), peer: w.peer };
    return this.ready;
  }

  _refused(msg) {
    const said = String(msg.reason).slice(0, 200);
    if (msg.code === 1) return this._fail("version_mismatch", `the daemon speaks another protocol version: ${said}`, false);
    if (msg.code === 4) return this._fail("auth_failed", "wrong key: the daemon refused this link's #key= (authentication failed)", false);
    if (msg.code === 3) return this._fail("auth_required", "the daemon requires its pre-shared key: open the link with #key=...", false);
    return this._fail("refused", `daemon error ${msg.code}: ${said}`, true);
  }

  _fail(kind, message, retry) {
    this.phase = "closed";
    return { kind: "failed", why: kind, message, retry };
  }
}
