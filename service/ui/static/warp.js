// The warp curve (body frame -> hand frame) on a 2D canvas: low-confidence stretches shaded, the
// per-frame confidence as a band under the plot, constraints where they are, the current frames.
// A click in the plot picks a (body frame, hand frame) pair; a click on the band jumps there.

const M = { left: 56, right: 12, top: 12, bottom: 48 };
const BAND = 12; // confidence band height, px, under the plot
const COLORS = {
  grid: "#2c3442", axis: "#8a94a6", curve: "#7fd1ff", low: "rgba(255, 170, 60, 0.18)", lowEdge: "#ffaa3c",
  applied: "#e8e8e8", added: "#ff5cd1", cursor: "#ffe066", picked: "#ff5cd1",
  sides: ["#7fd1ff", "#9dff8a"],
};

function niceStep(range, ticks) {
  const raw = range / ticks;
  const p = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw) || raw;
}

// Red (0) to green (1); grey where the alignment has no confidence.
function confidenceColor(c) {
  if (c === null || c === undefined) return "#444b58";
  const h = 120 * Math.min(Math.max(c, 0), 1);
  return `hsl(${h}, 70%, 45%)`;
}

export class WarpPlot {
  constructor(canvas, { onPick, onJump }) {
    this.canvas = canvas;
    this.onPick = onPick;
    this.onJump = onJump;
    this.data = null;
    this.cursor = { body: 0, hand: 0, following: true };
    canvas.addEventListener("click", (e) => this._click(e));
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  // warp: hand frame (or null) per body frame; confidence: [0..1 or null] per body frame, or null;
  // low: [[first, last], ...] body frames, or null; constraints: [{kind, body, hand, tolerance, added}];
  // sides: [{name, warp}] when each hand has a warp of its own (else empty: `warp` is the only curve).
  setData(data) {
    this.data = data;
    this.draw();
  }

  setCursor(body, hand, following) {
    this.cursor = { body, hand, following };
    this.draw();
  }

  get _plot() {
    const w = this.canvas.clientWidth, h = this.canvas.clientHeight;
    return { x0: M.left, x1: w - M.right, y0: M.top, y1: h - M.bottom };
  }

  _x(bodyFrame) {
    const p = this._plot;
    return p.x0 + (bodyFrame / Math.max(this.data.bodyFrames - 1, 1)) * (p.x1 - p.x0);
  }

  _y(handFrame) {
    const p = this._plot;
    return p.y1 - (handFrame / Math.max(this.data.handFrames - 1, 1)) * (p.y1 - p.y0);
  }

  _frames(px, py) {
    const p = this._plot;
    const body = ((px - p.x0) / (p.x1 - p.x0)) * (this.data.bodyFrames - 1);
    const hand = ((p.y1 - py) / (p.y1 - p.y0)) * (this.data.handFrames - 1);
    const clamp = (v, n) => Math.min(Math.max(Math.round(v), 0), n - 1);
    return { body: clamp(body, this.data.bodyFrames), hand: clamp(hand, this.data.handFrames) };
  }

  _click(e) {
    if (!this.data) return;
    const r = this.canvas.getBoundingClientRect();
    const px = e.clientX - r.left, py = e.clientY - r.top;
    const p = this._plot;
    if (px < p.x0 - 4 || px > p.x1 + 4) return;
    const { body, hand } = this._frames(px, py);
    if (py >= p.y0 && py <= p.y1) this.onPick(body, hand);
    else if (py > p.y1 + 2 && py <= p.y1 + 4 + BAND) this.onJump(body);
  }

  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (!w || !h) return;
    c.width = Math.round(w * dpr);
    c.height = Math.round(h * dpr);
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    if (!this.data) return;
    const d = this.data, p = this._plot;
    g.font = "11px system-ui, sans-serif";

    for (const [a, b] of d.low || []) {
      g.fillStyle = COLORS.low;
      g.fillRect(this._x(a), p.y0, Math.max(this._x(b) - this._x(a), 2), p.y1 - p.y0);
    }
    this._axes(g, p);

    const curves = d.sides && d.sides.length > 1 ? d.sides : [{ name: null, warp: d.warp }];
    curves.forEach((curve, i) => this._curve(g, curve.warp, curves.length > 1 ? COLORS.sides[i % 2] : COLORS.curve));
    if (curves.length > 1) {
      g.textAlign = "left";
      curves.forEach((curve, i) => {
        g.fillStyle = COLORS.sides[i % 2];
        g.fillText(`${curve.name} hand`, p.x0 + 8, p.y0 + 14 + 14 * i);
      });
    }

    for (const k of d.constraints) this._constraint(g, k);
    this._band(g, p);
    this._cursor(g, p);
  }

  _curve(g, warp, color) {
    g.strokeStyle = color;
    g.lineWidth = 1.5;
    g.beginPath();
    let drawing = false;
    warp.forEach((hand, body) => {
      if (hand === null) return (drawing = false);
      const x = this._x(body), y = this._y(hand);
      drawing ? g.lineTo(x, y) : g.moveTo(x, y);
      drawing = true;
    });
    g.stroke();
  }

  _axes(g, p) {
    const d = this.data;
    g.strokeStyle = COLORS.grid;
    g.fillStyle = COLORS.axis;
    g.lineWidth = 1;
    g.textAlign = "center";
    const sx = niceStep(d.bodyFrames, 8);
    for (let f = 0; f < d.bodyFrames; f += sx) {
      const x = this._x(f);
      g.beginPath(); g.moveTo(x, p.y0); g.lineTo(x, p.y1); g.stroke();
      g.fillText(String(f), x, p.y1 + BAND + 16);
    }
    g.textAlign = "right";
    const sy = niceStep(d.handFrames, 5);
    for (let f = 0; f < d.handFrames; f += sy) {
      const y = this._y(f);
      g.beginPath(); g.moveTo(p.x0, y); g.lineTo(p.x1, y); g.stroke();
      g.fillText(String(f), p.x0 - 6, y + 4);
    }
    g.textAlign = "center";
    g.fillText("body frame", (p.x0 + p.x1) / 2, p.y1 + BAND + 30);
    g.save();
    g.translate(14, (p.y0 + p.y1) / 2);
    g.rotate(-Math.PI / 2);
    g.fillText("hand frame", 0, 0);
    g.restore();
  }

  _band(g, p) {
    const d = this.data, y = p.y1 + 3;
    if (!d.confidence) {
      g.fillStyle = COLORS.axis;
      g.textAlign = "left";
      g.fillText("no per-frame confidence in this alignment", p.x0, y + 10);
      return;
    }
    const step = Math.max(1, Math.floor(d.bodyFrames / (p.x1 - p.x0)));
    for (let f = 0; f < d.bodyFrames; f += step) {
      g.fillStyle = confidenceColor(d.confidence[f]);
      g.fillRect(this._x(f), y, Math.max(this._x(f + step) - this._x(f), 1), BAND);
    }
    g.strokeStyle = COLORS.lowEdge;
    for (const [a, b] of d.low || []) g.strokeRect(this._x(a), y, Math.max(this._x(b) - this._x(a), 2), BAND);
  }

  _constraint(g, k) {
    g.strokeStyle = g.fillStyle = k.added ? COLORS.added : COLORS.applied;
    g.lineWidth = 1.5;
    if (k.kind === "pair") {
      const x = this._x(k.body), y = this._y(k.hand);
      if (k.tolerance > 0) {
        g.beginPath();
        g.moveTo(x, this._y(k.hand - k.tolerance));
        g.lineTo(x, this._y(k.hand + k.tolerance));
        g.stroke();
      }
      g.beginPath(); g.arc(x, y, 4, 0, 2 * Math.PI); g.fill();
    } else {
      const x0 = this._x(k.body[0]), x1 = this._x(k.body[1]), y0 = this._y(k.hand[0]), y1 = this._y(k.hand[1]);
      g.strokeRect(x0, y1, Math.max(x1 - x0, 2), Math.max(y0 - y1, 2));
    }
  }

  _cursor(g, p) {
    const { body, hand, following } = this.cursor;
    const x = this._x(body);
    g.strokeStyle = COLORS.cursor;
    g.lineWidth = 1;
    g.beginPath(); g.moveTo(x, p.y0); g.lineTo(x, p.y1 + BAND + 3); g.stroke();
    if (hand === null || hand === undefined) return;
    g.fillStyle = following ? COLORS.cursor : COLORS.picked;
    g.beginPath(); g.arc(x, this._y(hand), following ? 4 : 5, 0, 2 * Math.PI); g.fill();
  }
}
