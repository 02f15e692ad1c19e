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
  // The bridge's menu: the catalog's objects, the one held, the holding hand.
  menu: { objects: [], object: '', hand: 'right' },
  // The XR controls as drawn (read by tests and the developer console): whether shown,
  // each button's centre (page space), and every press with its frame time.
  controls: { shown: false, buttons: {}, presses: [] },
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
    send({ type: 'menu' });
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
  } else if (msg.type === 'menu') {
    view.menu = { objects: msg.objects, object: msg.object, hand: msg.hand };
    controls.refresh();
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
    controls.onFrame(time, freeHandPinch(hands));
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

// --- the controls in XR ------------------------------------------------------------------
// Once immersive, the 2D page is gone (on a Quest it is not shown; in the emulator the XR
// canvas covers it): the person reaches these with the free hand, the one not holding the
// object. A long pinch (SUMMON_MS) away from the panel summons it there, pinned in the room
// and facing them; another long pinch, or its Hide button, dismisses it. A pinch on a
// button presses it as the fingers close, once: not again until they open (hysteresis
// between PINCH_CLOSED_M and PINCH_OPEN_M). The holding hand's pinches are never read
// here: they are its grip on the object, and calibration's touch points.
const THUMB_TIP = 4, INDEX_TIP = 9;  // WebXR joints
const PINCH_CLOSED_M = 0.015, PINCH_OPEN_M = 0.03;
const SUMMON_MS = 700;
const PRESS_DEPTH_M = 0.05;  // how far in front of or behind the panel a pinch presses
const LIT_MS = 400;  // a pressed button shows it this long
const BUTTON_W = 0.135, BUTTON_H = 0.05, BUTTON_GAP = 0.01;
const BUTTONS = [  // id, row, column
  ['pause', 0, 0], ['hide', 0, 1],
  ['object', 1, 0], ['hand', 1, 1],
  ['calibrate-touch', 2, 0], ['calibrate-robot', 2, 1],
  ['check', 3, 0], ['end', 3, 1],
];

function buttonLabel(id) {
  switch (id) {
    case 'pause': return view.paused ? 'Resume streaming' : 'Pause streaming';
    case 'hide': return 'Hide controls';
    case 'object': return `Object: ${view.menu.object || '?'} >`;
    case 'hand': return `In my ${view.menu.hand} hand >`;
    case 'calibrate-touch': return 'Calibrate: touch';
    case 'calibrate-robot': return 'Calibrate: robot';
    case 'check': return 'Check calibration';
    default: return 'End session';
  }
}

// The panel is one opaque quad with one canvas (buttons drawn on it): one draw call and no
// blending, so that it costs the frame little (scripts/bench_page.py).
const PX_PER_M = 1536;  // canvas pixels per metre of panel: 1 px per 0.65 mm
const PANEL_W = 2 * BUTTON_W + 3 * BUTTON_GAP, PANEL_H = 4 * BUTTON_H + 5 * BUTTON_GAP;

function buttonCentre(row, column) {
  // In the panel's frame (m): x right, y up, the panel's centre at 0.
  return [(column - 0.5) * (BUTTON_W + BUTTON_GAP), (1.5 - row) * (BUTTON_H + BUTTON_GAP)];
}

function panelMesh() {
  const canvas = document.createElement('canvas');
  canvas.width = Math.round(PANEL_W * PX_PER_M / 4) * 4;
  canvas.height = Math.round(PANEL_H * PX_PER_M / 4) * 4;
  const texture = new THREE.CanvasTexture(canvas);
  // Seen from arm's length the canvas is about as fine as the display: no mipmaps to
  // build on every redraw, one texture read per pixel.
  texture.generateMipmaps = false;
  texture.minFilter = THREE.LinearFilter;
  const mesh = new THREE.Mesh(new THREE.PlaneGeometry(PANEL_W, PANEL_H),
    new THREE.MeshBasicMaterial({ map: texture }));
  mesh.userData = { canvas, texture, drawn: '' };
  return mesh;
}

function drawPanel(mesh, labels, lit) {
  const key = `${labels.join('|')}|${lit}`;
  if (mesh.userData.drawn === key) return;
  mesh.userData.drawn = key;
  const { canvas, texture } = mesh.userData;
  const ctx = canvas.getContext('2d');
  const px = canvas.width / PANEL_W;
  ctx.fillStyle = '#101010';
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.font = `bold ${Math.round(0.017 * px)}px sans-serif`;
  ctx.textAlign = 'center';
  ctx.textBaseline = 'middle';
  BUTTONS.forEach(([id, row, column], i) => {
    const [x, y] = buttonCentre(row, column);
    const cx = (x + PANEL_W / 2) * px, cy = (PANEL_H / 2 - y) * px;
    const w = BUTTON_W * px, h = BUTTON_H * px;
    ctx.fillStyle = id === lit ? '#33ccff' : '#2a2a2a';
    ctx.fillRect(cx - w / 2, cy - h / 2, w, h);
    ctx.strokeStyle = '#33ccff';
    ctx.lineWidth = 6;
    ctx.strokeRect(cx - w / 2 + 3, cy - h / 2 + 3, w - 6, h - 6);
    ctx.fillStyle = id === lit ? '#000000' : '#ffffff';
    ctx.fillText(labels[i], cx, cy, w - 20);
  });
  texture.needsUpdate = true;
}

const controlsPanel = panelMesh();
controlsPanel.visible = false;
scene.add(controlsPanel);

function freeHandPinch(hands) {
  // The free hand's thumb and index tips: how far apart, and the point between them.
  const free = view.menu.hand === 'left' ? 'right' : 'left';
  const hand = hands.find((h) => h.hand === free);
  if (!hand || !hand.tracked) return null;
  const p = poseBuffers[free];
  const at = (j) => new THREE.Vector3(p[16 * j + 12], p[16 * j + 13], p[16 * j + 14]);
  const thumb = at(THUMB_TIP), index = at(INDEX_TIP);
  return { gap: thumb.distanceTo(index), point: thumb.add(index).multiplyScalar(0.5) };
}

function nextObject() {
  const { objects, object } = view.menu;
  return objects.length ? objects[(objects.indexOf(object) + 1) % objects.length] : null;
}

const ACTIONS = {
  pause: () => setPaused(!view.paused),
  hide: () => controls.show(null),
  object: () => { const name = nextObject(); if (name) send({ type: 'object', name }); },
  hand: () => send({ type: 'hand', hand: view.menu.hand === 'left' ? 'right' : 'left' }),
  'calibrate-touch': () => calibrate('touch'),
  'calibrate-robot': () => calibrate('robot'),
  check: () => check(),
  end: () => (session ? session.end() : null),
};

const controls = {
  pinching: false, since: 0, used: false, lit: null, litUntil: 0,

  onFrame(time, pinch) {
    if (this.lit && time >= this.litUntil) {
      this.lit = null;
      this.refresh();
    }
    if (!pinch) {  // the free hand not tracked: its next pinch starts afresh
      this.pinching = false;
      return;
    }
    if (!this.pinching && pinch.gap < PINCH_CLOSED_M) {
      this.pinching = true;
      this.since = time;
      const id = this.buttonAt(pinch.point);
      this.used = Boolean(id);
      if (id) this.press(id, time);
    } else if (this.pinching && pinch.gap > PINCH_OPEN_M) {
      this.pinching = false;
    } else if (this.pinching && !this.used && time - this.since >= SUMMON_MS) {
      this.used = true;  // a long pinch away from every button
      this.show(controlsPanel.visible ? null : pinch.point);
    }
  },

  buttonAt(point) {
    if (!controlsPanel.visible) return null;
    const local = controlsPanel.worldToLocal(point.clone());
    if (Math.abs(local.z) > PRESS_DEPTH_M) return null;
    for (const [id, row, column] of BUTTONS) {
      const [x, y] = buttonCentre(row, column);
      if (Math.abs(local.x - x) <= BUTTON_W / 2 && Math.abs(local.y - y) <= BUTTON_H / 2) {
        return id;
      }
    }
    return null;
  },

  press(id, time) {
    view.controls.presses.push({ id, t: time, at: performance.now() });
    this.lit = id;
    this.litUntil = time + LIT_MS;
    ACTIONS[id]();
    this.refresh();
  },

  show(point) {
    // At `point`, facing the person's eyes (tilted up toward them when held low); null
    // hides it.
    controlsPanel.visible = Boolean(point);
    if (point) {
      controlsPanel.position.copy(point);
      controlsPanel.lookAt(renderer.xr.getCamera().position);
    }
    this.refresh();
  },

  refresh() {
    drawPanel(controlsPanel, BUTTONS.map(([id]) => buttonLabel(id)), this.lit);
    controlsPanel.updateMatrixWorld(true);
    const buttons = {};
    if (controlsPanel.visible) {
      for (const [id, row, column] of BUTTONS) {
        const [x, y] = buttonCentre(row, column);
        buttons[id] = controlsPanel.localToWorld(new THREE.Vector3(x, y, 0)).toArray();
      }
    }
    view.controls.shown = controlsPanel.visible;
    view.controls.buttons = buttons;
  },
};
controls.refresh();

function setPaused(paused) {
  view.paused = paused;
  document.getElementById('pause').textContent = paused ? 'Resume streaming' : 'Pause streaming';
  controls.refresh();
}

document.getElementById('start').onclick = () => start();
document.getElementById('calibrate-touch').onclick = () => calibrate('touch');
document.getElementById('calibrate-robot').onclick = () => calibrate('robot');
document.getElementById('check').onclick = () => check();
document.getElementById('pause').onclick = () => setPaused(!view.paused);

// For tests and for a developer driving the emulator from the console.
window.handoverPage = {
  start, calibrate, check, view, emulator,
  undo: () => send({ type: 'calibrate', action: 'undo', method: 'touch' }),
  end: () => (session ? session.end() : null),
  pause: (paused = true) => setPaused(paused),
  get connected() { return Boolean(socket && socket.readyState === WebSocket.OPEN); },
  get inSession() { return Boolean(session); },
};
connect();
