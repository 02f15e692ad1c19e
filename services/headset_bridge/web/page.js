// The headset page: streams both hands to the bridge at the headset's frame rate and draws,
// in passthrough, what the robot intends (the grasp preview as a ghost gripper at the
// object, the heading pose, the handover state). The bridge does the thinking: this page
// sends WebXR's joints as they are (25 column-major 4x4 matrices per hand, 'local-floor'
// space) and draws the poses the bridge sends back, already in that space.
// Protocol: services/headset_bridge/webxr.py (msgpack over the WebSocket /ws).
// ?emulate=quest3 runs Meta's WebXR emulator (iwer) as the headset: a desktop browser
// or a test then stands in for a Quest 3.
import * as THREE from 'three';
import { encode, decode } from '@msgpack/msgpack';

const PROTOCOL = 1;
const JOINTS = 25;
const REPORT_EVERY_MS = 200;
const MAX_BUFFERED = 16384;  // bytes waiting in the WebSocket: about five frames
const STATE_COLOURS = {
  'approaching': 0x33ccff, 'grasping': 0xffcc33, 'done': 0x33ff66,
  'tracking lost': 0xff4444, 'waiting': 0x999999, 'calibrating': 0xcc66ff,
  'not calibrated': 0xff8800, 'bring closer': 0xff66cc,
};

const params = new URLSearchParams(location.search);
const statusBox = document.getElementById('status');
let emulator = null;
if (params.get('emulate') === 'quest3') {
  const iwer = await import('iwer');
  emulator = new iwer.XRDevice(iwer.metaQuest3);
  emulator.installRuntime({ forceInstall: true });
  emulator.primaryInputMode = 'hand';
}

// --- what the page shows ----------------------------------------------------------------

const view = {
  state: 'waiting', text: 'waiting for the robot', preview: null, calibration: null,
  drawnFrames: 0, lastDrawn: null, lastJoints: {}, framesDropped: 0, paused: false,
};

function gripperGhost(opacity, wire) {
  // The Franka hand in its TCP frame: z the approach direction, fingers apart along y,
  // the TCP between the fingertips.
  const group = new THREE.Group();
  const material = new THREE.MeshBasicMaterial({
    color: 0x33ccff, transparent: true, opacity, wireframe: wire, depthWrite: false,
  });
  const add = (sx, sy, sz, x, y, z) => {
    const mesh = new THREE.Mesh(new THREE.BoxGeometry(sx, sy, sz), material);
    mesh.position.set(x, y, z);
    group.add(mesh);
  };
  add(0.02, 0.018, 0.05, 0, 0.04, -0.02);   // fingers
  add(0.02, 0.018, 0.05, 0, -0.04, -0.02);
  add(0.06, 0.2, 0.06, 0, 0, -0.075);       // hand
  group.userData.material = material;
  group.visible = false;
  return group;
}

function textPanel() {
  const canvas = document.createElement('canvas');
  canvas.width = 1024; canvas.height = 320;
  const texture = new THREE.CanvasTexture(canvas);
  const mesh = new THREE.Mesh(new THREE.PlaneGeometry(0.48, 0.15),
    new THREE.MeshBasicMaterial({ map: texture, transparent: true, depthWrite: false }));
  mesh.userData = { canvas, texture, text: '' };
  return mesh;
}

function writePanel(panel, text, colour) {
  if (panel.userData.text === text + colour) return;
  panel.userData.text = text + colour;
  const { canvas, texture } = panel.userData;
  const ctx = canvas.getContext('2d');
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = 'rgba(0, 0, 0, 0.55)';
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = '#' + colour.toString(16).padStart(6, '0');
  ctx.font = '40px sans-serif';
  wrap(ctx, text, canvas.width - 32).slice(0, 6)
    .forEach((line, i) => ctx.fillText(line, 16, 52 + 50 * i));
  texture.needsUpdate = true;
}

function wrap(ctx, text, width) {
  // Instructions are sentences: break them into lines that fit the panel.
  const lines = [];
  for (const paragraph of text.split('\n')) {
    let line = '';
    for (const word of paragraph.split(' ')) {
      const next = line ? `${line} ${word}` : word;
      if (ctx.measureText(next).width > width && line) {
        lines.push(line);
        line = word;
      } else {
        line = next;
      }
    }
    lines.push(line);
  }
  return lines;
}

function setPose(object, pose) {
  object.position.set(pose[0], pose[1], pose[2]);
  object.quaternion.set(pose[3], pose[4], pose[5], pose[6]);
}

// --- the bridge -------------------------------------------------------------------------

let socket = null;
// The pairing token of the link the bridge prints: without it the bridge refuses the
// WebSocket (anyone on the Wi-Fi could otherwise steer the arm).
const token = params.get('token') || '';
function connect() {
  if (!token) {
    statusBox.textContent = 'Not paired: open the link the bridge printed (it ends with ?token=...)';
    return;
  }
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  socket = new WebSocket(`${scheme}://${location.host}/ws?token=${encodeURIComponent(token)}`);
  socket.binaryType = 'arraybuffer';
  let opened = false;
  socket.onopen = () => {
    opened = true;
    statusBox.textContent = 'connected to the bridge';
    for (const id of ['start', 'calibrate-touch', 'calibrate-robot', 'check', 'pause']) {
      document.getElementById(id).disabled = false;
    }
  };
  socket.onclose = (event) => {
    statusBox.textContent = opened
      ? `bridge connection closed (${event.code} ${event.reason}); retrying`
      : 'the bridge refused this link\'s token, or cannot be reached; retrying';
    // Refused (another headset is paired): ask again now and then, not every second.
    setTimeout(connect, event.code === 4000 ? 5000 : 1000);
  };
  socket.onmessage = (event) => onBridge(decode(new Uint8Array(event.data)));
}

function send(message) {
  if (!socket || socket.readyState !== WebSocket.OPEN) return;
  // A slow link: drop hand frames rather than queue them (a late hand is a wrong target).
  if (message.type === 'hands' && socket.bufferedAmount > MAX_BUFFERED) {
    view.framesDropped += 1;
    return;
  }
  socket.send(encode({ v: PROTOCOL, ...message }));
}

function onBridge(msg) {
  if (msg.type === 'preview') {
    view.preview = msg;
    view.state = msg.state;
    view.text = msg.text;
  } else if (msg.type === 'status') {
    view.state = msg.state;
    const c = view.calibration;
    view.text = msg.text + (c && c.done && c.residual_mm !== null
      ? `\ncalibration residual ${c.residual_mm} mm` : '');
    if (msg.state !== 'approaching') view.preview = msg.keep_preview ? view.preview : null;
  } else if (msg.type === 'calibration') {
    view.calibration = msg;
    view.state = msg.done ? 'waiting' : 'calibrating';
    view.text = msg.text;
  } else if (msg.type === 'refused') {
    view.text = `refused: ${msg.reason}`;
  }
  statusBox.textContent = view.text;
}

// --- the immersive session --------------------------------------------------------------

const scene = new THREE.Scene();
const ghost = gripperGhost(0.45, false);
const heading = gripperGhost(0.9, true);
const panel = textPanel();
const pinchMarks = new THREE.Group();
scene.add(ghost, heading, panel, pinchMarks);
let renderer = null;
let session = null;
let frameSeq = 0;
let lastReport = 0;
const poseBuffers = { left: new Float32Array(JOINTS * 16), right: new Float32Array(JOINTS * 16) };
const radiiBuffers = { left: new Float32Array(JOINTS), right: new Float32Array(JOINTS) };

async function start(mode = 'immersive-ar') {
  if (session) return session;
  renderer = renderer || new THREE.WebGLRenderer({ antialias: true, alpha: true });
  renderer.setClearColor(0x000000, 0);  // passthrough shows where nothing is drawn
  renderer.xr.enabled = true;
  renderer.xr.setReferenceSpaceType('local-floor');
  // The emulator renders a Quest 3's 2064 x 2208 per eye in software: a fifth of that
  // keeps it at the headset's frame rate on a laptop (a real Quest renders in full).
  renderer.xr.setFramebufferScaleFactor(emulator ? 0.2 : 1.0);
  document.body.appendChild(renderer.domElement);
  session = await navigator.xr.requestSession(mode, {
    requiredFeatures: ['hand-tracking', 'local-floor'],
  });
  await renderer.xr.setSession(session);
  send({ type: 'session', state: 'started', mode });
  session.addEventListener('end', () => {
    send({ type: 'session', state: 'ended', mode });
    renderer.setAnimationLoop(null);
    session = null;
  });
  renderer.setAnimationLoop(onFrame);
  return session;
}

function handsOf(frame, space) {
  const hands = [];
  for (const source of frame.session.inputSources) {
    const hand = source.hand;
    if (!hand || !(source.handedness in poseBuffers)) continue;
    const poses = poseBuffers[source.handedness];
    const radii = radiiBuffers[source.handedness];
    const tracked = frame.fillPoses(hand.values(), space, poses)
      && frame.fillJointRadii(hand.values(), radii);
    if (emulator) view.lastJoints[source.handedness] = Array.from(poses);  // for tests
    hands.push({
      hand: source.handedness, tracked,
      poses: new Uint8Array(poses.buffer.slice(0)),
      radii: new Uint8Array(radii.buffer.slice(0)),
      valid: new Uint8Array(JOINTS).fill(tracked ? 1 : 0),
    });
  }
  return hands;
}

function onFrame(time, frame) {
  const space = renderer.xr.getReferenceSpace();
  if (frame && space) {
    frameSeq += 1;
    const hands = handsOf(frame, space);
    // Paused, the robot is not steered (the bridge sees the hand lost); the page still
    // draws what the robot intends.
    if (!view.paused) send({ type: 'hands', seq: frameSeq, t: time / 1000, hands });
  }
  draw();
  renderer.render(scene, renderer.xr.getCamera());
  report(time);
}

function draw() {
  const colour = STATE_COLOURS[view.state] ?? 0xffffff;
  const p = view.preview;
  ghost.visible = Boolean(p) && view.state !== 'calibrating';
  heading.visible = ghost.visible && p.alpha > 0.002;
  if (ghost.visible) {
    setPose(ghost, p.grasp_pose);
    setPose(heading, p.heading_pose);
    ghost.userData.material.color.setHex(colour);
    heading.userData.material.color.setHex(colour);
    panel.position.set(p.grasp_pose[0], p.grasp_pose[1] + 0.15, p.grasp_pose[2]);
  } else {
    // Without a preview the panel floats in front of the person's eyes.
    const camera = renderer.xr.getCamera();
    const ahead = new THREE.Vector3(0, -0.1, -0.6).applyQuaternion(camera.quaternion);
    panel.position.copy(camera.position).add(ahead);
  }
  panel.quaternion.copy(renderer.xr.getCamera().quaternion);
  writePanel(panel, view.text, colour);
  const c = view.calibration;
  pinchMarks.clear();
  if (c && !c.done) {
    for (const point of c.points) {
      const mark = new THREE.Mesh(new THREE.SphereGeometry(0.008),
        new THREE.MeshBasicMaterial({ color: 0xcc66ff }));
      mark.position.set(point[0], point[1], point[2]);
      pinchMarks.add(mark);
    }
  }
  view.drawnFrames += 1;
  view.lastDrawn = {
    frame: view.drawnFrames, state: view.state, text: view.text,
    ghost: ghost.visible, heading: heading.visible,
    ghost_position: ghost.visible ? ghost.position.toArray() : null,
    heading_position: heading.visible ? heading.position.toArray() : null,
    colour, marks: pinchMarks.children.length,
  };
}

function report(time) {
  if (time - lastReport < REPORT_EVERY_MS) return;
  lastReport = time;
  const d = view.lastDrawn;
  send({ type: 'drawn', seq: d.frame, ghost: d.ghost, heading: d.heading, state: d.state });
}

function calibrate(method) {
  send({ type: 'calibrate', action: 'start', method });
  return start();
}

function check() {
  // A stored calibration holds only while the headset keeps its frame: one pinch at the
  // base-front mark says whether it still does.
  send({ type: 'calibrate', action: 'check', method: 'touch' });
  return start();
}

document.getElementById('start').onclick = () => start();
document.getElementById('calibrate-touch').onclick = () => calibrate('touch');
document.getElementById('calibrate-robot').onclick = () => calibrate('robot');
document.getElementById('check').onclick = () => check();
document.getElementById('pause').onclick = (event) => {
  view.paused = !view.paused;
  event.target.textContent = view.paused ? 'Resume streaming' : 'Pause streaming';
};

// For tests and for a developer driving the emulator from the console.
window.handoverPage = {
  start, calibrate, check, view, emulator,
  undo: () => send({ type: 'calibrate', action: 'undo', method: 'touch' }),
  end: () => (session ? session.end() : null),
  pause: (paused = true) => { view.paused = paused; },
  get connected() { return Boolean(socket && socket.readyState === WebSocket.OPEN); },
  get inSession() { return Boolean(session); },
};
connect();
