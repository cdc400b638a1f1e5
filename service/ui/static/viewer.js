// One BVH clip in a three.js view: skeleton lines and joint dots, posed at any (fractional) frame,
// orbit and zoom with the mouse, the camera optionally staying on one joint (zoom on the hand).
import * as THREE from "three";
import { BVHLoader } from "./vendor/three/BVHLoader.js";
import { OrbitControls } from "./vendor/three/OrbitControls.js";

const BACKGROUND = 0x1b2029;

// Which side a joint name says, if any: "RightHand", "mixamorig:LeftHand", "r_wrist", "LHand", "hand_l".
export function sideOf(name) {
  const lower = name.toLowerCase();
  if (lower.includes("left")) return "left";
  if (lower.includes("right")) return "right";
  const tokens = name.split(/[^A-Za-z0-9]+|(?<=[a-z])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])/).map((t) => t.toLowerCase());
  if (tokens.includes("l")) return "left";
  if (tokens.includes("r")) return "right";
  return null;
}

function countDescendants(bone) {
  let n = -1;
  bone.traverse(() => n++);
  return n;
}

function boxOf(bones) {
  const box = new THREE.Box3();
  const p = new THREE.Vector3();
  for (const b of bones) box.expandByPoint(b.getWorldPosition(p));
  return box;
}

export class ClipView {
  constructor(canvas, { color = 0x7fd1ff } = {}) {
    this.canvas = canvas;
    this.color = color;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 1e6);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener("change", () => this.render());
    this.followed = null;
    this.frame = 0;
    new ResizeObserver(() => this.resize()).observe(canvas);
  }

  // Parses the BVH text; the clip's frames are BVHLoader's keyframes, 0..frames-1.
  load(text) {
    const { skeleton, clip } = new BVHLoader().parse(text);
    this.bones = skeleton.bones;
    this.root = this.bones[0];
    const joints = this.bones.filter((b) => b.name !== "ENDSITE");
    if (clip.tracks.length !== 2 * joints.length) throw new Error("BVH: unexpected tracks");
    // BVHLoader makes a position then a quaternion track per joint, in the file's joint order.
    this.tracks = clip.tracks.map((track, i) => ({
      target: joints[i >> 1][i % 2 ? "quaternion" : "position"],
      interpolant: track.createInterpolant(),
    }));
    this.times = clip.tracks[0].times;
    this.frames = this.times.length;
    this.frameTime = this.frames > 1 ? this.times[1] - this.times[0] : 1 / 30;
    this.scene.add(this.root);
    const lines = new THREE.SkeletonHelper(this.root);
    lines.material.color.set(this.color);
    this.scene.add(lines);
    this.pose(0);
    this.size = boxOf(this.bones).getSize(new THREE.Vector3()).length() || 1;
    this._addJointDots();
    this._addFloor();
  }

  _addJointDots() {
    const geometry = new THREE.SphereGeometry(1, 10, 8);
    const material = new THREE.MeshBasicMaterial({ color: 0xffffff });
    // Small enough not to hide the bones either side (fingers are short; zoomed in, they matter).
    // A joint at its parent's place (zero offset) has no dot of its own.
    const length = (b) => (b.parent && b.parent.isBone ? b.position.length() : Infinity);
    const next = (b) => b.children.filter((c) => c.isBone).flatMap((c) => (length(c) > 0 ? [length(c)] : next(c)));
    for (const bone of this.bones) {
      if (length(bone) === 0) continue;
      const r = Math.min(this.size * 0.004, 0.12 * Math.min(length(bone), ...next(bone)));
      if (!(r > 0)) continue;
      const dot = new THREE.Mesh(geometry, material);
      dot.scale.setScalar(r);
      bone.add(dot);
    }
  }

  _addFloor() {
    // A standing body is taller than wide: its tall axis is up (Y in most BVH, Z in some).
    const extent = boxOf(this.bones).getSize(new THREE.Vector3());
    this.zUp = extent.z > 1.5 * extent.y && extent.z > extent.x;
    if (this.zUp) this.camera.up.set(0, 0, 1);
    const grid = new THREE.GridHelper(this.size * 6, 24, 0x3a4456, 0x2a3140);
    if (this.zUp) grid.rotation.x = Math.PI / 2;
    this.scene.add(grid);
  }

  // Poses the skeleton at a frame (fractional frames interpolate; out of range clamps).
  pose(frame) {
    const f = Math.min(Math.max(frame, 0), this.frames - 1);
    const i = Math.min(Math.floor(f), this.frames - 1);
    const t = i + 1 < this.frames ? this.times[i] + (f - i) * (this.times[i + 1] - this.times[i]) : this.times[i];
    for (const { target, interpolant } of this.tracks) target.fromArray(interpolant.evaluate(t));
    this.root.updateMatrixWorld(true);
    this.frame = f;
    this._keepFollowing();
  }

  // The joint with the most joints under it among those named like a hand or wrist of `side`.
  findHand(side, name) {
    const named = name && this.bones.find((b) => b.name === name);
    if (named) return named;
    const candidates = this.bones.filter((b) => /hand|wrist/i.test(b.name) && !/thumb|index|middle|ring|pinky|finger/i.test(b.name)
                                                && (!side || side === "both" || sideOf(b.name) === side));
    candidates.sort((a, b) => countDescendants(b) - countDescendants(a));
    return candidates[0] || null;
  }

  // Camera looks at `bone` (plus `offset`) from `distance`, keeping its direction, and stays on it
  // as it moves.
  follow(bone, distance, offset = new THREE.Vector3()) {
    this.followed = bone;
    this.offset = offset;
    this.recenter = false;
    const target = bone.getWorldPosition(new THREE.Vector3()).add(offset);
    const direction = this.camera.position.clone().sub(this.controls.target);
    if (direction.lengthSq() === 0) direction.set(...(this.zUp ? [0.35, -1, 0.25] : [0.35, 0.25, 1]));
    this.controls.target.copy(target);
    this.camera.position.copy(target).add(direction.setLength(distance));
    this.camera.near = distance / 100;
    this.camera.far = distance * 100 + this.size * 10;
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  // The whole skeleton in view, the camera moving with the root (a walk stays in the picture), or
  // with the centre of all joints (a hand clip turning about its wrist stays in the picture).
  frameAll({ recenter = false } = {}) {
    const center = boxOf(this.bones).getCenter(new THREE.Vector3());
    const root = this.root.getWorldPosition(new THREE.Vector3());
    this.follow(this.root, this.size * 1.6, center.sub(root));
    this.recenter = recenter;
  }

  // Close on `bone` (a hand), the camera on its far side from the rest of the body, so nothing of
  // the body comes between.
  zoomOn(bone) {
    const at = bone.getWorldPosition(new THREE.Vector3());
    const away = at.clone().sub(boxOf(this.bones).getCenter(new THREE.Vector3()));
    const up = this.camera.up.clone();
    away.addScaledVector(up, -away.dot(up)).normalize().addScaledVector(up, 0.5);
    this.camera.position.copy(at).add(away);
    this.controls.target.copy(at);
    this.follow(bone, this.spanOf(bone) * 2.5);
  }

  // Size of the joints under `bone` (a hand's span), for the zoom distance.
  spanOf(bone) {
    const bones = [];
    bone.traverse((b) => b.isBone && bones.push(b));
    return boxOf(bones).getSize(new THREE.Vector3()).length() || this.size * 0.1;
  }

  _keepFollowing() {
    if (!this.followed) return;
    const now = this.recenter ? boxOf(this.bones).getCenter(new THREE.Vector3())
      : this.followed.getWorldPosition(new THREE.Vector3()).add(this.offset);
    const delta = now.sub(this.controls.target);
    this.controls.target.add(delta);
    this.camera.position.add(delta);
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.canvas;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }
}
