// mitvol view's page: the viewer (viewer.js) over HTTP to the `mitvol view` server.
//
// The session's token comes from the address the server printed (…/?token=…). The
// server answers API requests only with it; it travels in a header, never in a
// cookie, so no other page (another port of this host included) is sent it.
import { mount } from "./viewer.js";

const TOKEN = new URLSearchParams(location.search).get("token") || "";

function api(path, options = {}) {
  return fetch(path, { ...options, headers: { ...(options.headers || {}), "X-Mitvol-Token": TOKEN } });
}

function post(path, body) {
  return api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
}

async function errorOf(r) {
  try { return (await r.json()).error || r.statusText; } catch { return `${r.status} ${r.statusText}`; }
}

export const httpTransport = {
  async state() {
    const r = await api("/api/state");
    if (!r.ok) throw new Error(await errorOf(r));
    return r.json();
  },
  async render(body) {
    const r = await post("/api/render", body);
    if (!r.ok) return { status: r.status, error: await errorOf(r) };
    const h = r.headers;
    const meta = {
      request: Number(h.get("X-Request")), renderMs: Number(h.get("X-Render-Ms")), size: h.get("X-Image-Size"),
      preview: h.get("X-Preview") === "1", level: Number(h.get("X-Level")), spp: Number(h.get("X-Spp")),
      step: Number(h.get("X-Step-Size")), compiled: Number(h.get("X-Kernels-Compiled")),
    };
    return { status: 200, meta, blob: await r.blob() };
  },
  async save(body) {
    const r = await post("/api/save", body);
    let json = {};
    try { json = await r.json(); } catch { json = { error: `${r.status} ${r.statusText}` }; }
    return { status: r.status, json };
  },
};

const root = document.getElementById("mitvol");
const viewer = mount(root, httpTransport);
root.focus();            // the page is the viewer: its keys work from the start
// For tests and scripts driving the page.
window.viewerState = viewer.state;
window.viewerBusy = viewer.busy;
