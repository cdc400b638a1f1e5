// /ui/jobs/{id}: the spliced result and the hand clip playing side by side, the warp curve, and
// "fix it there": pins and regions added on the spot, resubmitted with from_job.
import { age, api, apiJson, clearError, downloadLink, el, showError } from "./api.js";
import { ClipView } from "./viewer.js";
import { WarpPlot } from "./warp.js";

const jobId = decodeURIComponent(location.pathname.replace(/\/+$/, "").split("/").pop());
const $ = (id) => document.getElementById(id);
const errorBox = $("error");

// Page state. `hand` is the hand frame shown: the warp's while following, else the one picked.
const S = {
  job: null, alignment: null, plot: null,
  nBody: 0, nHand: 0, bodyDt: 1 / 30, handDt: 1 / 30, // frames and frame times, from the alignment
  bodyView: null, handView: null, // the 3D views, when the clips are BVH
  frame: 0, hand: 0, following: true, playing: false, speed: 1, clock: 0, lastTick: 0,
  items: [], // constraints as edited: {kind: "pair"|"region", spec (as submitted), body, hand, tolerance, added}
};

// For automation and tests.
window.handspliceViewer = {
  ready: false,
  get frame() { return S.frame; },
  get handFrame() { return S.hand; },
  get frames() { return S.nBody; },
  get pins() { return S.items.filter((i) => i.kind === "pair").map((i) => ({ body_frame: i.body, hand_frame: i.hand, tolerance: i.tolerance, added: i.added })); },
  get regions() { return S.items.filter((i) => i.kind === "region").map((i) => ({ ...i.spec, added: i.added })); },
  setFrame: (n) => setFrame(n),
  setHandFrame: (n) => setHand(n),
};

// ------------------------------------------------------------------ job summary

function optionsText(options) {
  return Object.entries(options).filter(([, v]) => v !== null).map(([k, v]) => `${k}=${JSON.stringify(v)}`).join(" ");
}

function summary(job) {
  const meta = Object.entries(job.metadata || {}).map(([k, v]) => `${k}=${typeof v === "string" ? v : JSON.stringify(v)}`).join(" ");
  const status = el("span", { class: `status ${job.status}` },
    job.status === "running" && job.progress != null ? `running · ${job.stage || ""} ${Math.round(job.progress * 100)}%` : job.status);
  const parts = [
    el("div", {}, status, ` created ${age(job.created_at)}`,
       job.parent_job ? el("span", {}, " · resubmitted from ", el("a", { href: `/ui/jobs/${job.parent_job}` }, job.parent_job.slice(0, 8))) : null),
    el("div", {}, "body ", el("strong", {}, job.body.filename), " · hand ", el("strong", {}, job.hand.filename),
       job.options ? el("span", { class: "small" }, ` · options ${optionsText(job.options)}`) : null),
    meta ? el("div", { class: "small" }, `metadata ${meta}`) : null,
  ];
  if (job.status === "succeeded") {
    parts.push(el("div", { class: "small" }, "downloads: ",
      downloadLink(job.links.result, "result"), " · ", downloadLink(job.links.alignment, "alignment"), " · ",
      downloadLink(job.links.report, "report")));
  }
  $("summary").replaceChildren(...parts.filter(Boolean));
  if (job.error) showError(errorBox, { code: job.error.code, message: job.error.message, name: "job" });
}

// ------------------------------------------------------------------ frames

function warpAt(frame) {
  const warp = S.alignment.hand_frame_for_body_frame;
  if (warp[frame] !== null) return warp[frame];
  // An open end leaves body frames unmatched: show the nearest matched hand frame, as the splice does.
  for (let d = 1; d < warp.length; d++) {
    if (warp[frame - d] != null) return warp[frame - d];
    if (warp[frame + d] != null) return warp[frame + d];
  }
  return 0;
}

function clampFrame(n, count) {
  return Math.min(Math.max(Math.round(Number(n) || 0), 0), count - 1);
}

function setFrame(n, { keepClock = false } = {}) {
  if (!S.nBody) return;
  S.frame = clampFrame(n, S.nBody);
  if (!keepClock) S.clock = S.frame * S.bodyDt;
  if (S.following) S.hand = warpAt(S.frame);
  show();
}

function setHand(n) {
  if (!S.nHand) return;
  S.following = false;
  S.hand = clampFrame(n, S.nHand);
  show();
}

function follow(on) {
  S.following = on;
  if (on) S.hand = warpAt(S.frame);
  show();
}

// Everything that depends on the current frames: poses, controls, the plot's cursor.
function show() {
  for (const [view, frame] of [[S.bodyView, S.frame], [S.handView, S.hand]]) {
    if (!view) continue;
    view.pose(frame);
    view.render();
  }
  const warp = S.alignment.hand_frame_for_body_frame[S.frame];
  const conf = S.alignment.confidence ? S.alignment.confidence[S.frame] : undefined;
  $("timeline").value = S.frame;
  $("frame-label").textContent = `body ${S.frame} / ${S.nBody - 1}  ${(S.frame * S.bodyDt).toFixed(3)} s`;
  $("hand-frame").value = S.following ? S.hand.toFixed(2) : S.hand;
  $("follow").checked = S.following;
  $("hand-label").textContent = [
    warp === null ? "unmatched body frame (open end)" : `warp: ${warp.toFixed(2)}`,
    conf === undefined ? null : `confidence: ${conf === null ? "—" : conf.toFixed(2)}`,
  ].filter(Boolean).join(" · ");
  const pin = $("pin-form");
  pin.body.value = S.frame;
  pin.hand.value = Math.round(S.hand);
  S.plot.setCursor(S.frame, S.hand, S.following);
}

// ------------------------------------------------------------------ playback

function tick(now) {
  if (!S.playing) return;
  const dt = S.lastTick ? (now - S.lastTick) / 1000 : 0;
  S.lastTick = now;
  S.clock += dt * S.speed;
  let f = Math.floor(S.clock / S.bodyDt + 1e-6);
  if (f >= S.nBody) {
    S.clock = 0;
    f = 0;
  }
  if (f !== S.frame) setFrame(f, { keepClock: true });
  requestAnimationFrame(tick);
}

function play(on) {
  S.playing = on;
  $("play").textContent = on ? "pause" : "play";
  if (on) {
    if (!S.following) follow(true);
    S.lastTick = 0;
    requestAnimationFrame(tick);
  }
}

// ------------------------------------------------------------------ constraints

// A pin's frame; given as a time, the nearest frame (frame times from the alignment, else 30 fps).
function frameOf(spec, side) {
  const frame = spec[`${side}_frame`];
  return frame != null ? frame : Math.round(spec[`${side}_time`] / (side === "body" ? S.bodyDt : S.handDt));
}

function itemsFrom(constraints) {
  const c = constraints || {};
  return [
    ...(c.pairs || []).map((spec) => ({ kind: "pair", spec, body: frameOf(spec, "body"), hand: frameOf(spec, "hand"),
      tolerance: spec.tolerance || 0, added: false })),
    ...(c.regions || []).map((spec) => ({ kind: "region", spec, body: spec.body, hand: spec.hand, tolerance: spec.tolerance || 0, added: false })),
  ];
}

function constraintsJson() {
  const pairs = S.items.filter((i) => i.kind === "pair").map((i) => i.spec);
  const regions = S.items.filter((i) => i.kind === "region").map((i) => i.spec);
  return JSON.stringify({ pairs, regions });
}

function renderConstraints() {
  const rows = S.items.map((item, k) => {
    const body = item.kind === "pair" ? String(item.body) : `${item.body[0]}–${item.body[1]}`;
    const hand = item.kind === "pair" ? String(item.hand) : `${item.hand[0]}–${item.hand[1]}`;
    const jump = el("button", { type: "button", onclick: () => { setFrame(item.kind === "pair" ? item.body : item.body[0]); } }, "go");
    const remove = el("button", { type: "button", class: "remove", onclick: () => { S.items.splice(k, 1); changed(); } }, "remove");
    return el("tr", { class: item.added ? "added" : "" },
      el("td", {}, item.kind === "pair" ? "pin" : "region", item.added ? " (new)" : ""),
      el("td", {}, body), el("td", {}, hand), el("td", {}, String(item.tolerance)),
      el("td", {}, S.nBody ? jump : null), el("td", {}, remove));
  });
  $("constraints").querySelector("tbody").replaceChildren(...rows);
  if (!rows.length) $("constraints").querySelector("tbody").append(el("tr", {}, el("td", { colSpan: 6, class: "small" }, "no constraints: fully automatic")));
}

function changed() {
  renderConstraints();
  if (S.plot) S.plot.setData(plotData());
}

function number(form, name) {
  const v = form[name].value;
  return v === "" ? NaN : Number(v);
}

function addPin(e) {
  e.preventDefault();
  const f = $("pin-form");
  const body = number(f, "body"), hand = number(f, "hand"), tolerance = number(f, "tolerance") || 0;
  if (!Number.isInteger(body) || !Number.isInteger(hand) || body < 0 || hand < 0 || tolerance < 0) {
    return showError($("fix-error"), { code: "pin_invalid", message: "a pin needs a body frame and a hand frame (whole numbers ≥ 0) and a tolerance ≥ 0" });
  }
  clearError($("fix-error"));
  const spec = { body_frame: body, hand_frame: hand, ...(tolerance ? { tolerance } : {}) };
  S.items.push({ kind: "pair", spec, body, hand, tolerance, added: true });
  changed();
}

function regionCorner(which) {
  const f = $("region-form");
  f[`body${which}`].value = S.frame;
  f[`hand${which}`].value = Math.round(S.hand);
}

function addRegion(e) {
  e.preventDefault();
  const f = $("region-form");
  const [b0, b1, h0, h1] = ["body0", "body1", "hand0", "hand1"].map((n) => number(f, n));
  const tolerance = number(f, "tolerance") || 0;
  if (![b0, b1, h0, h1].every(Number.isInteger) || b0 < 0 || h0 < 0 || b1 < b0 || h1 < h0) {
    return showError($("fix-error"), { code: "region_invalid", message: "a region needs first ≤ last body frames and first ≤ last hand frames (whole numbers ≥ 0)" });
  }
  clearError($("fix-error"));
  const spec = { body: [b0, b1], hand: [h0, h1], ...(tolerance ? { tolerance } : {}) };
  S.items.push({ kind: "region", spec, body: spec.body, hand: spec.hand, tolerance, added: true });
  changed();
}

async function resubmit() {
  const button = $("resubmit");
  button.disabled = true;
  clearError($("fix-error"));
  const form = new FormData();
  form.append("from_job", jobId);
  form.append("constraints", constraintsJson());
  try {
    const job = await apiJson("/v1/jobs", { method: "POST", body: form });
    location.assign(`/ui/jobs/${encodeURIComponent(job.id)}`);
  } catch (err) {
    showError($("fix-error"), err);
    button.disabled = false;
  }
}

// ------------------------------------------------------------------ loading

function plotData() {
  const a = S.alignment;
  return {
    warp: a.hand_frame_for_body_frame, bodyFrames: S.nBody, handFrames: S.nHand,
    confidence: Array.isArray(a.confidence) ? a.confidence : null,
    low: Array.isArray(a.low_confidence) ? a.low_confidence : null,
    constraints: S.items,
    sides: Object.entries(a.warps || {})
      .filter(([, w]) => Array.isArray(w.hand_frame_for_body_frame))
      .map(([name, w]) => ({ name, warp: w.hand_frame_for_body_frame })),
  };
}

function lowConfidenceList() {
  const low = S.alignment.low_confidence;
  const box = $("low-list");
  if (!Array.isArray(low)) return box.replaceChildren();
  if (!low.length) return box.replaceChildren(el("span", { class: "small" }, "no low-confidence stretches"));
  box.replaceChildren(el("span", { class: "small" }, "low confidence: "),
    ...low.map(([a, b]) => el("button", { type: "button", class: "chip", onclick: () => { follow(true); setFrame(a); } }, `frames ${a}–${b}`)));
}

function zoomOnHand() {
  const side = (S.alignment.sides || [])[0];
  const named = S.job.options?.joint_map?.body?.[side]?.hand;
  const hand = S.bodyView?.findHand(side, named);
  if (hand) S.bodyView.zoomOn(hand);
  S.bodyView?.render();
}

function wholeBody() {
  S.bodyView?.frameAll();
  S.bodyView?.render();
}

function wire() {
  $("timeline").max = S.nBody - 1;
  $("timeline").addEventListener("input", (e) => setFrame(e.target.value));
  $("step-back").addEventListener("click", () => setFrame(S.frame - 1));
  $("step-forward").addEventListener("click", () => setFrame(S.frame + 1));
  $("play").addEventListener("click", () => play(!S.playing));
  $("speed").addEventListener("change", (e) => { S.speed = Number(e.target.value); });
  $("hand-back").addEventListener("click", () => setHand(Math.round(S.hand) - 1));
  $("hand-forward").addEventListener("click", () => setHand(Math.round(S.hand) + 1));
  $("hand-frame").addEventListener("change", (e) => setHand(e.target.value));
  $("hand-frame").max = S.nHand - 1;
  $("follow").addEventListener("change", (e) => follow(e.target.checked));
  $("view-hand").addEventListener("click", zoomOnHand);
  $("view-body").addEventListener("click", wholeBody);
  $("region-start").addEventListener("click", () => regionCorner(0));
  $("region-end").addEventListener("click", () => regionCorner(1));
  document.addEventListener("keydown", (e) => {
    if (e.target.closest("input, select, textarea, dialog")) return;
    if (e.key === " ") { e.preventDefault(); play(!S.playing); }
    else if (e.key === "ArrowLeft") e.shiftKey ? setHand(Math.round(S.hand) - 1) : setFrame(S.frame - 1);
    else if (e.key === "ArrowRight") e.shiftKey ? setHand(Math.round(S.hand) + 1) : setFrame(S.frame + 1);
  });
}

// The 3D view of a clip, or null (with the reason shown) when it is not BVH (an FBX or USD take).
function clipView(canvas, text, color, what) {
  if (!/^\s*HIERARCHY\b/.test(text.slice(0, 4096))) {
    showError(errorBox, { code: "viewer_unsupported", message: `the ${what} is not BVH: the 3D view plays BVH only; the warp curve and constraints still work` });
    canvas.hidden = true;
    return null;
  }
  const view = new ClipView(canvas, { color });
  view.load(text);
  return view;
}

async function loadPlayer() {
  const [result, hand, alignment] = await Promise.all([
    api(`/v1/jobs/${encodeURIComponent(jobId)}/preview/result`).then((r) => r.text()),
    api(`/v1/jobs/${encodeURIComponent(jobId)}/preview/hand`).then((r) => r.text()),
    apiJson(S.job.links.alignment),
  ]);
  $("player").hidden = false;
  $("body-name").textContent = S.job.result_filename;
  $("hand-name").textContent = S.job.hand.filename;
  S.alignment = alignment;
  S.nBody = alignment.hand_frame_for_body_frame.length;
  S.nHand = alignment.hand.frames;
  S.bodyDt = 1 / alignment.body.fps;
  S.handDt = 1 / alignment.hand.fps;
  S.bodyView = clipView($("body-view"), result, 0x7fd1ff, "result");
  S.handView = clipView($("hand-view"), hand, 0xffc46b, "hand clip");
  S.items = itemsFrom(S.job.constraints);
  S.plot = new WarpPlot($("warp"), {
    onPick: (body, handFrame) => { setFrame(body); setHand(handFrame); },
    onJump: (body) => { follow(true); setFrame(body); },
  });
  S.plot.setData(plotData());
  lowConfidenceList();
  wire();
  S.bodyView?.resize();
  S.handView?.resize();
  wholeBody();
  S.handView?.frameAll({ recenter: true });
  setFrame(0);
  renderConstraints();
}

async function main() {
  $("job-id").textContent = jobId.slice(0, 8);
  document.title = `handsplice · job ${jobId.slice(0, 8)}`;
  $("pin-form").addEventListener("submit", addPin);
  $("region-form").addEventListener("submit", addRegion);
  $("resubmit").addEventListener("click", resubmit);
  try {
    S.job = await apiJson(`/v1/jobs/${encodeURIComponent(jobId)}`);
    while (S.job.status === "queued" || S.job.status === "running") {
      summary(S.job);
      await new Promise((resolve) => setTimeout(resolve, 1000));
      S.job = await apiJson(`/v1/jobs/${encodeURIComponent(jobId)}`);
    }
    summary(S.job);
    $("fix").hidden = S.job.status === "canceled"; // a canceled job's files are gone
    S.items = itemsFrom(S.job.constraints);
    renderConstraints();
    if (S.job.status !== "succeeded") return;
    await loadPlayer();
    if (S.bodyView && S.handView) requestAnimationFrame(() => { window.handspliceViewer.ready = true; });
  } catch (err) {
    showError(errorBox, err);
  }
}

main();
