// mitvol in a notebook: the viewer (viewer.js) over Jupyter's comm channel, as an
// anywidget front end. The kernel's widget (mitvol/viewer/widget.py) answers the
// same requests the web server answers, with the same render service: the
// controls, their requests and the refinement are viewer.js's, only the transport
// differs. So it works wherever the notebook's own messages go (JupyterLab,
// Notebook 7, a remote kernel), with no port of its own.
//
// Messages, front end -> kernel: {type: "state" | "render" | "save", id, body}; the
// kernel answers {type: "reply", id, ...} (a frame's PNG as the message's buffer),
// and sends {type: "state", state} when the notebook's code changed the state.
// A model may be shown in several outputs: each view's ids carry its own prefix.
import { mount } from "./viewer.js";

export function commTransport(model) {
  const prefix = Math.random().toString(36).slice(2);
  let next = 0;
  const pending = new Map();
  const listeners = [];
  const onMessage = (msg, buffers) => {
    if (msg.type === "reply" && pending.has(msg.id)) {
      const resolve = pending.get(msg.id);
      pending.delete(msg.id);
      resolve({ msg, buffers: buffers || [] });
    } else if (msg.type === "state") {
      for (const fn of listeners) fn(msg.state);
    }
  };
  model.on("msg:custom", onMessage);
  const call = (type, body) => new Promise((resolve) => {
    const id = `${prefix}:${++next}`;
    pending.set(id, resolve);
    model.send({ type, id, body });
  });
  return {
    async state() {
      const { msg } = await call("state", {});
      if (msg.error) throw new Error(msg.error);
      return msg.info;
    },
    async render(body) {
      const { msg, buffers } = await call("render", body);
      if (msg.status !== 200) return { status: msg.status, error: msg.error };
      const m = msg.meta;
      const meta = { request: m.request, renderMs: m.render_ms, size: m.size, preview: m.preview, level: m.level,
                     spp: m.spp, step: m.step, compiled: m.compiled };
      return { status: 200, meta, blob: new Blob([buffers[0]], { type: "image/png" }) };
    },
    async save(body) {
      const { msg } = await call("save", body);
      return { status: msg.status, json: msg.json };
    },
    onState(fn) { listeners.push(fn); },
    close() { model.off("msg:custom", onMessage); },
  };
}

export default {
  render({ model, el }) {
    const root = document.createElement("div");
    root.classList.add("mitvol-widget");
    const height = () => root.style.setProperty("--mitvol-height", `${model.get("height")}px`);
    height();
    model.on("change:height", height);
    el.append(root);
    const transport = commTransport(model);
    const viewer = mount(root, transport);
    transport.onState((state) => viewer.setState(state));
    root.mitvolViewer = viewer;          // for tests and scripts driving the page
    return () => {
      model.off("change:height", height);
      transport.close();
      viewer.destroy();
    };
  },
};
