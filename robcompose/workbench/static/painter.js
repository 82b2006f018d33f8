// The Manual mask painter: a plain 2D canvas over the frame at native resolution.
// Runs as gr.HTML's js_on_load (``element`` is the component's root). The mask lives here as
// one byte per frame pixel; strokes are drawn into it and shown at once, without a server
// round trip. The server reads it on Apply / Refine (window.robcomposePainter.payload()) and
// sends frames and refined masks back through load() (see views/manual_mask.py).
//
// Frame pixel (c, r) covers [c, c+1) x [r, r+1) (CONVENTIONS.md). The view shows frame point
// (ox + u / s, oy + v / s) at canvas CSS pixel (u, v): s = CSS px per frame px.
(() => {
  const root = element.querySelector(".rp-root");
  const canvas = root.querySelector("canvas");
  const info = root.querySelector(".rp-info");
  const sizeInput = root.querySelector(".rp-size");
  const ctx = canvas.getContext("2d");
  const TINT = [255, 0, 255];
  const st = {
    W: 0, H: 0, img: null, mask: null, overlay: null, octx: null, odata: null,
    s: 1, ox: 0, oy: 0, tool: "brush", radius: 4, box: null, focus: null,
    undo: [], redo: [], drag: null, cursor: null, strokes: 0, token: "",
  };

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(50, root.querySelector(".rp-stage").clientWidth);
    const h = Math.max(200, Math.round(Math.min(640, window.innerHeight * 0.7)));
    canvas.style.width = w + "px";
    canvas.style.height = h + "px";
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    draw();
  }

  function cssSize() {
    return [canvas.clientWidth || 1, canvas.clientHeight || 1];
  }

  // ---- overlay: the mask tinted, its outline opaque --------------------------------------
  function paintOverlay(x0, y0, x1, y1) {
    if (!st.mask) return;
    const W = st.W, H = st.H, m = st.mask, d = st.odata.data;
    x0 = Math.max(0, x0 - 1); y0 = Math.max(0, y0 - 1);
    x1 = Math.min(W, x1 + 1); y1 = Math.min(H, y1 + 1);
    for (let y = y0; y < y1; y++) {
      for (let x = x0; x < x1; x++) {
        const i = y * W + x, j = 4 * i;
        if (!m[i]) { d[j + 3] = 0; continue; }
        const edge = x === 0 || y === 0 || x === W - 1 || y === H - 1 ||
          !m[i - 1] || !m[i + 1] || !m[i - W] || !m[i + W];
        d[j] = TINT[0]; d[j + 1] = TINT[1]; d[j + 2] = TINT[2];
        d[j + 3] = edge ? 255 : 105;
      }
    }
    if (x1 > x0 && y1 > y0) st.octx.putImageData(st.odata, 0, 0, x0, y0, x1 - x0, y1 - y0);
  }

  function draw() {
    const dpr = window.devicePixelRatio || 1;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#3a3a3a";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!st.img) return;
    const k = dpr * st.s;
    ctx.setTransform(k, 0, 0, k, -st.ox * k, -st.oy * k);
    ctx.imageSmoothingEnabled = false;
    // Only the frame pixels in view are drawn: at 800 % a 1600x1200 frame shows a few
    // thousand of its two million pixels, and software rendering pays for every one.
    const [cw, ch] = cssSize();
    const x0 = Math.max(0, Math.floor(st.ox)), y0 = Math.max(0, Math.floor(st.oy));
    const x1 = Math.min(st.W, Math.ceil(st.ox + cw / st.s) + 1);
    const y1 = Math.min(st.H, Math.ceil(st.oy + ch / st.s) + 1);
    if (x1 > x0 && y1 > y0) {
      const [w, h] = [x1 - x0, y1 - y0];
      ctx.drawImage(st.img, x0, y0, w, h, x0, y0, w, h);
      if (st.overlay) ctx.drawImage(st.overlay, x0, y0, w, h, x0, y0, w, h);
    }
    ctx.lineWidth = 2 / st.s;
    if (st.box) {
      ctx.strokeStyle = "#ffd400";
      ctx.strokeRect(st.box[0], st.box[1], st.box[2], st.box[3]);
    }
    const drag = st.drag;
    if (drag && drag.kind === "lasso" && drag.points.length > 1) {
      ctx.strokeStyle = drag.add ? "#ff00ff" : "#00e5ff";
      ctx.beginPath();
      ctx.moveTo(drag.points[0][0], drag.points[0][1]);
      for (const p of drag.points) ctx.lineTo(p[0], p[1]);
      ctx.stroke();
    }
    if (drag && drag.kind === "box") {
      const [x, y, w, h] = rectOf(drag.start, drag.end);
      ctx.strokeStyle = "#ffd400";
      ctx.strokeRect(x, y, w, h);
    }
    if (st.cursor && (st.tool === "brush" || st.tool === "erase")) {
      ctx.strokeStyle = st.tool === "brush" ? "#ff00ff" : "#00e5ff";
      ctx.lineWidth = 1 / st.s;
      ctx.beginPath();
      ctx.arc(st.cursor[0], st.cursor[1], st.radius, 0, 2 * Math.PI);
      ctx.stroke();
    }
    const z = Math.round(st.s * 100);
    info.textContent = `${st.W}x${st.H} px · zoom ${z} % · brush ${st.radius} px · ` +
      `${st.painted} px painted` + (st.box ? ` · box ${st.box.map(Math.round).join(", ")}` : "");
  }
  st.painted = 0;  // counted when a stroke ends (not per pointer move)
  st.count = () => { let n = 0; if (st.mask) for (const v of st.mask) n += v; return n; };

  let pending = false;
  function redraw() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; draw(); });
  }

  // ---- view ---------------------------------------------------------------------------
  function frameAt(ev) {
    const r = canvas.getBoundingClientRect();
    return [st.ox + (ev.clientX - r.left) / st.s, st.oy + (ev.clientY - r.top) / st.s];
  }

  function fitTo(x, y, w, h) {
    const [cw, ch] = cssSize();
    st.s = Math.min(cw / w, ch / h);
    st.ox = x + w / 2 - cw / (2 * st.s);
    st.oy = y + h / 2 - ch / (2 * st.s);
    draw();
  }

  function zoomAt(factor, u, v) {
    const fx = st.ox + u / st.s, fy = st.oy + v / st.s;
    const [cw, ch] = cssSize();
    const least = Math.min(cw / Math.max(1, st.W), ch / Math.max(1, st.H), 1) / 2;
    st.s = Math.min(64, Math.max(least, st.s * factor));
    st.ox = fx - u / st.s;
    st.oy = fy - v / st.s;
    redraw();
  }

  // ---- editing ------------------------------------------------------------------------
  function snapshot() {
    st.undo.push(st.mask.slice());
    if (st.undo.length > 40) st.undo.shift();
    st.redo = [];
  }

  function stamp(cx, cy, value) {
    const r = st.radius, W = st.W, H = st.H, m = st.mask;
    const x0 = Math.max(0, Math.floor(cx - r)), x1 = Math.min(W, Math.ceil(cx + r));
    const y0 = Math.max(0, Math.floor(cy - r)), y1 = Math.min(H, Math.ceil(cy + r));
    for (let y = y0; y < y1; y++) {
      const dy = y + 0.5 - cy;
      for (let x = x0; x < x1; x++) {
        const dx = x + 0.5 - cx;
        if (dx * dx + dy * dy <= r * r) m[y * W + x] = value;
      }
    }
    paintOverlay(x0, y0, x1, y1);
  }

  function line(a, b, value) {
    const n = Math.max(1, Math.ceil(Math.hypot(b[0] - a[0], b[1] - a[1]) / Math.max(0.5, st.radius / 2)));
    for (let k = 1; k <= n; k++) {
      stamp(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n, value);
    }
  }

  function fillPolygon(points, value) {
    // Pixels whose centre lies inside the polygon (the canvas fill rule at pixel centres).
    const xs = points.map((p) => p[0]), ys = points.map((p) => p[1]);
    const x0 = Math.max(0, Math.floor(Math.min(...xs))), x1 = Math.min(st.W, Math.ceil(Math.max(...xs)));
    const y0 = Math.max(0, Math.floor(Math.min(...ys))), y1 = Math.min(st.H, Math.ceil(Math.max(...ys)));
    if (x1 <= x0 || y1 <= y0) return;
    const tmp = document.createElement("canvas");
    tmp.width = x1 - x0; tmp.height = y1 - y0;
    const t = tmp.getContext("2d");
    t.fillStyle = "#fff";
    t.beginPath();
    t.moveTo(points[0][0] - x0, points[0][1] - y0);
    for (const p of points) t.lineTo(p[0] - x0, p[1] - y0);
    t.closePath();
    t.fill();
    const a = t.getImageData(0, 0, tmp.width, tmp.height).data;
    for (let y = y0; y < y1; y++) {
      for (let x = x0; x < x1; x++) {
        if (a[4 * ((y - y0) * tmp.width + (x - x0)) + 3] >= 128) st.mask[y * st.W + x] = value;
      }
    }
    paintOverlay(x0, y0, x1, y1);
  }

  function rectOf(a, b) {
    const x = Math.min(a[0], b[0]), y = Math.min(a[1], b[1]);
    return [x, y, Math.abs(b[0] - a[0]), Math.abs(b[1] - a[1])];
  }

  function done() {
    st.painted = st.count();
    st.strokes += 1;
    root.dataset.strokes = String(st.strokes);
    draw();
  }

  canvas.addEventListener("contextmenu", (ev) => ev.preventDefault());
  canvas.addEventListener("wheel", (ev) => {
    if (!st.img) return;
    ev.preventDefault();
    const r = canvas.getBoundingClientRect();
    zoomAt(Math.exp(-ev.deltaY * 0.0015), ev.clientX - r.left, ev.clientY - r.top);
  }, { passive: false });

  canvas.addEventListener("pointerdown", (ev) => {
    if (!st.img) return;
    canvas.setPointerCapture(ev.pointerId);
    const p = frameAt(ev);
    if (ev.button === 1 || ev.button === 2 || st.tool === "pan" || ev.shiftKey) {
      st.drag = { kind: "pan", u: ev.clientX, v: ev.clientY, ox: st.ox, oy: st.oy };
      return;
    }
    if (ev.button !== 0) return;
    if (st.tool === "brush" || st.tool === "erase") {
      snapshot();
      st.drag = { kind: "paint", last: p, value: st.tool === "brush" ? 1 : 0 };
      stamp(p[0], p[1], st.drag.value);
      redraw();
    } else if (st.tool === "lasso" || st.tool === "lasso-erase") {
      st.drag = { kind: "lasso", points: [p], add: st.tool === "lasso" };
    } else if (st.tool === "box") {
      st.drag = { kind: "box", start: p, end: p };
    }
  });

  canvas.addEventListener("pointermove", (ev) => {
    if (!st.img) return;
    const p = frameAt(ev);
    st.cursor = p;
    const drag = st.drag;
    if (!drag) { redraw(); return; }
    if (drag.kind === "pan") {
      st.ox = drag.ox - (ev.clientX - drag.u) / st.s;
      st.oy = drag.oy - (ev.clientY - drag.v) / st.s;
    } else if (drag.kind === "paint") {
      line(drag.last, p, drag.value);
      drag.last = p;
    } else if (drag.kind === "lasso") {
      drag.points.push(p);
    } else if (drag.kind === "box") {
      drag.end = p;
    }
    redraw();
  });

  function finish(ev) {
    const drag = st.drag;
    st.drag = null;
    if (!drag) return;
    if (drag.kind === "lasso" && drag.points.length > 2) {
      snapshot();
      fillPolygon(drag.points, drag.add ? 1 : 0);
      done();
    } else if (drag.kind === "box") {
      const b = rectOf(drag.start, drag.end);
      st.box = b[2] >= 2 && b[3] >= 2 ? b : null;
      done();
    } else if (drag.kind === "paint") {
      done();
    } else {
      draw();
    }
  }
  canvas.addEventListener("pointerup", finish);
  canvas.addEventListener("pointercancel", finish);
  canvas.addEventListener("pointerleave", () => { st.cursor = null; redraw(); });

  // Three times the painted pixels' box (at least 48 px), else the box the server sent.
  function robotBox() {
    let x0 = st.W, y0 = st.H, x1 = -1, y1 = -1;
    for (let y = 0; y < st.H; y++) {
      const row = y * st.W;
      for (let x = 0; x < st.W; x++) {
        if (st.mask[row + x]) {
          if (x < x0) x0 = x;
          if (x > x1) x1 = x;
          if (y < y0) y0 = y;
          y1 = y;
        }
      }
    }
    if (x1 < 0) return st.focus || [0, 0, st.W, st.H];
    const side = Math.max(48, 3 * Math.max(x1 + 1 - x0, y1 + 1 - y0));
    return [(x0 + x1 + 1 - side) / 2, (y0 + y1 + 1 - side) / 2, side, side];
  }

  // ---- toolbar ------------------------------------------------------------------------
  function setTool(tool) {
    st.tool = tool;
    root.querySelectorAll("[data-tool]").forEach((b) => b.classList.toggle("rp-on", b.dataset.tool === tool));
    canvas.style.cursor = tool === "pan" ? "grab" : "crosshair";
  }
  root.querySelectorAll("[data-tool]").forEach((b) => b.addEventListener("click", () => setTool(b.dataset.tool)));
  const actions = {
    "zoom-in": () => { const [w, h] = cssSize(); zoomAt(1.5, w / 2, h / 2); },
    "zoom-out": () => { const [w, h] = cssSize(); zoomAt(1 / 1.5, w / 2, h / 2); },
    "fit": () => fitTo(0, 0, st.W, st.H),
    "robot": () => fitTo(...robotBox()),
    "undo": () => {
      if (!st.undo.length) return;
      st.redo.push(st.mask); st.mask = st.undo.pop(); paintOverlay(0, 0, st.W, st.H); done();
    },
    "redo": () => {
      if (!st.redo.length) return;
      st.undo.push(st.mask); st.mask = st.redo.pop(); paintOverlay(0, 0, st.W, st.H); done();
    },
    "clear": () => { snapshot(); st.mask.fill(0); st.box = null; paintOverlay(0, 0, st.W, st.H); done(); },
  };
  root.querySelectorAll("[data-act]").forEach((b) => b.addEventListener("click", () => {
    if (st.img) actions[b.dataset.act]();
  }));
  sizeInput.addEventListener("input", () => { st.radius = Number(sizeInput.value) / 2; draw(); });

  // ---- server side --------------------------------------------------------------------
  function maskFromImage(image) {
    const t = document.createElement("canvas");
    t.width = st.W; t.height = st.H;
    const c = t.getContext("2d");
    c.drawImage(image, 0, 0);
    const d = c.getImageData(0, 0, st.W, st.H).data;
    const m = new Uint8Array(st.W * st.H);
    for (let i = 0; i < m.length; i++) m[i] = d[4 * i] > 127 ? 1 : 0;
    return m;
  }

  function loadImage(url) {
    return new Promise((resolve, reject) => {
      const im = new Image();
      im.onload = () => resolve(im);
      im.onerror = reject;
      im.src = url;
    });
  }

  async function load(text) {
    if (!text) return;
    const data = JSON.parse(text);
    if (data.frame) {
      st.img = await loadImage(data.frame);
      st.W = st.img.naturalWidth; st.H = st.img.naturalHeight;
      st.overlay = document.createElement("canvas");
      st.overlay.width = st.W; st.overlay.height = st.H;
      st.octx = st.overlay.getContext("2d");
      st.odata = st.octx.createImageData(st.W, st.H);
      st.mask = new Uint8Array(st.W * st.H);
      st.undo = []; st.redo = []; st.box = null;
      st.focus = data.focus || [0, 0, st.W, st.H];
      if (data.brush_px) { sizeInput.value = String(data.brush_px); st.radius = data.brush_px / 2; }
    } else if (st.mask) {
      snapshot();
    }
    if (!st.mask) return;
    if (data.mask) st.mask = maskFromImage(await loadImage(data.mask));
    else if (data.frame) st.mask.fill(0);
    if ("box" in data) st.box = data.box;
    paintOverlay(0, 0, st.W, st.H);
    resize();
    if (data.frame) fitTo(...st.focus);
    st.token = data.token || "";
    root.dataset.token = st.token;
    done();
  }

  function payload() {
    if (!st.mask) return "";
    const t = document.createElement("canvas");
    t.width = st.W; t.height = st.H;
    const c = t.getContext("2d");
    const im = c.createImageData(st.W, st.H);
    for (let i = 0; i < st.mask.length; i++) {
      const v = st.mask[i] ? 255 : 0;
      im.data[4 * i] = v; im.data[4 * i + 1] = v; im.data[4 * i + 2] = v; im.data[4 * i + 3] = 255;
    }
    c.putImageData(im, 0, 0);
    return JSON.stringify({ mask: t.toDataURL("image/png"), box: st.box, width: st.W, height: st.H });
  }

  window.robcomposePainter = {
    load, payload, setTool,
    view: () => ({ s: st.s, ox: st.ox, oy: st.oy, W: st.W, H: st.H, strokes: st.strokes,
                   painted: st.painted, box: st.box }),
  };
  new ResizeObserver(resize).observe(root.querySelector(".rp-stage"));
  setTool("brush");
  resize();
})();
