// The live channel: Server-Sent Events read with fetch streaming (so the bearer token goes in a header,
// never in a URL). Reconnects with back-off after a lost connection or a server restart; stops on `end`.

import { authHeaders } from "./api.js";

function parseEvent(block) {
  let event = "message";
  const data = [];
  for (const line of block.split("\n")) {
    if (!line || line.startsWith(":")) continue;
    const i = line.indexOf(":");
    const field = i < 0 ? line : line.slice(0, i);
    let value = i < 0 ? "" : line.slice(i + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (field === "event") event = value;
    else if (field === "data") data.push(value);
  }
  return { event, data: data.join("\n") };
}

export class LiveStream {
  // handlers: onEvent(name, data), onStatus("connecting"|"open"|"reconnected"|"lost"), onUnauthorized(), onGone()
  constructor(sessionId, handlers) {
    this.sessionId = sessionId;
    this.h = handlers;
    this.closed = false;
    this.ended = false;
    this.controller = null;
    this.everOpened = false;
  }

  start() { this._run(); return this; }

  close() {
    this.closed = true;
    if (this.controller) this.controller.abort();
  }

  async _run() {
    let failures = 0;
    while (!this.closed && !this.ended) {
      this.controller = new AbortController();
      this.h.onStatus(failures ? "lost" : "connecting");
      try {
        const r = await fetch(`/api/v1/sessions/${this.sessionId}/live`, {
          headers: { ...authHeaders(), Accept: "text/event-stream" },
          signal: this.controller.signal,
          cache: "no-store",
        });
        if (r.status === 401) { this.h.onUnauthorized(); return; }
        if (r.status === 404) { this.h.onGone(); return; }
        if (!r.ok || !r.body) throw new Error(`HTTP ${r.status}`);
        this.h.onStatus(this.everOpened ? "reconnected" : "open");
        this.everOpened = true;
        failures = 0;
        const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
        let buf = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buf += value.replace(/\r\n?/g, "\n");
          let i;
          while ((i = buf.indexOf("\n\n")) >= 0) {
            const block = buf.slice(0, i);
            buf = buf.slice(i + 2);
            const ev = parseEvent(block);
            if (!ev.data) continue;
            let data;
            try { data = JSON.parse(ev.data); } catch { continue; }
            if (ev.event === "end" || ev.event === "expired") this.ended = true;
            if (ev.event === "restart") { this.controller.abort(); break; }  // the server goes down: reconnect
            this.h.onEvent(ev.event, data);
            if (ev.event === "expired") { this.h.onUnauthorized(); return; }
          }
          if (this.ended || this.closed) { this.controller.abort(); return; }
          if (this.controller.signal.aborted) break;
        }
      } catch (e) {
        if (this.closed) return;
      }
      if (this.closed || this.ended) return;
      failures += 1;
      this.h.onStatus("lost");
      await new Promise((res) => setTimeout(res, Math.min(500 * 2 ** Math.min(failures, 3), 4000)));
    }
  }
}
