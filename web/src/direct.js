// The direct session: the daemon that served the page, over a WebSocket at /stream.
// The handshake, key, frame tags and sequence rules are the UDP clients' (session.js,
// receiver.js); frames come on the WebSocket, one per message, the moment the daemon
// makes them. A lost connection is retried with a growing pause, as the Python
// client's reconnects.

import { ClientSession } from "./session.js";

export class DirectSource {
  constructor(url, psk, place, { say, now }) {
    Object.assign(this, { url, psk, place, say, now });
    this.ws = null;
    this.session = null;
    this.stopped = false;
    this.retry = 0.5;
    this.statusTimer = null;
    this.received = 0;
    this.bytes = 0;
    this.frames = 0; // frame messages and their bytes (the rest: calibrations, statuses)
    this.frameBytes = 0;
    this.tracker = "";
  }

  start() {
    if (this.stopped) return;
    this.say(`connecting to ${this.url}`);
    const ws = (this.ws = new WebSocket(this.url));
    ws.binaryType = "arraybuffer";
    const session = (this.session = new ClientSession(this.psk));
    ws.onopen = () => {
      session.start();
      this.flush();
    };
    ws.onmessage = (ev) => this.receive(new Uint8Array(ev.data));
    ws.onclose = (ev) => this.closed(ev);
    ws.onerror = () => {};
  }

  flush() {
    for (const data of this.session.takeOutgoing()) this.ws.send(data);
  }

  receive(data) {
    this.received += 1;
    this.bytes += data.length;
    const now = this.now();
    for (const ev of this.session.receive(data)) {
      switch (ev.kind) {
        case "frame":
          this.frames += 1;
          this.frameBytes += ev.data.length;
          this.place.frame(ev.data, now);
          break;
        case "calibration":
          this.place.calibration(ev.data, now);
          break;
        case "ready":
          this.retry = 0.5;
          this.place.startSession(ev.sessionId, ev.frameKey, ev.firstIndex);
          this.session.subscribe();
          this.say(`connected to ${ev.peer || "the daemon"}${ev.frameKey ? " (key proved)" : ""}`);
          clearInterval(this.statusTimer);
          this.statusTimer = setInterval(() => {
            this.session.requestStatus();
            this.flush();
          }, 1000);
          break;
        case "status": {
          const f = ev.fields;
          const state = f.get("tracking");
          const why = f.get("tracking_reason");
          this.tracker = typeof state === "string" ? state + (typeof why === "string" && why ? ` — ${why}` : "") : "";
          break;
        }
        case "failed":
          this.place.refuse(ev.why, ev.message);
          this.say(ev.message, true);
          if (!ev.retry) this.stopped = true;
          this.ws.close();
          break;
        case "malformed":
          this.place.refuse("malformed_message", `message refused: ${ev.detail}`);
          break;
        case "error":
          this.place.refuse("daemon_error", `daemon error ${ev.code}: ${String(ev.reason).slice(0, 200)}`);
          break;
        case "bye":
          this.say(`the daemon closed the session${ev.reason ? ": " + String(ev.reason).slice(0, 200) : ""}`);
          break;
      }
    }
    this.flush();
  }

  closed(ev) {
    clearInterval(this.statusTimer);
    if (this.stopped) return;
    const why = ev.reason ? `: ${ev.reason}` : "";
    this.say(`connection to the daemon lost${why}; reconnecting in ${this.retry.toFixed(1)} s`, true);
    setTimeout(() => this.start(), this.retry * 1000);
    this.retry = Math.min(8, this.retry * 2);
  }

  close() {
    this.stopped = true;
    if (this.session) this.session.close();
    if (this.ws && this.ws.readyState === WebSocket.OPEN) {
      this.flush();
      this.ws.close();
    }
  }
}
