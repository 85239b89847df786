// skillcell web: the cell in 3D, the last decision, the GTN, the controls; fed by /api/stream.
// Everything from the bus is shown as text (textContent), never parsed as HTML.
import * as THREE from './three.module.min.js';
import { OrbitControls } from './OrbitControls.js';
import { OBJLoader } from './OBJLoader.js';

const $ = (id) => document.getElementById(id);
const SVG = 'http://www.w3.org/2000/svg';
const page = {
  scene: null, bodies: {}, arm: [], render: () => {}, webgl: false,
  current: null, highlights: [], plan: [], planGoal: null, stateRate: 0, lastState: null,
  durations: {}, running: null, chosen: null, predictions: [], took: { actual: 0, expected: 0 },
  refusals: [],
};
window.skillcell = page;   // for the browser tests and the curious

function el(tag, text, cls) {
  const e = document.createElement(tag);
  if (text !== undefined) e.textContent = text;
  if (cls) e.className = cls;
  return e;
}

function setPose(obj, p) {
  obj.position.set(p[0], p[1], p[2]);
  obj.quaternion.set(p[3], p[4], p[5], p[6]);
}

function partMesh(part, color) {
  let geometry;
  if (part.kind === 'box') {
    geometry = new THREE.BoxGeometry(...part.size);
  } else {
    geometry = new THREE.CylinderGeometry(part.size[0], part.size[0], part.size[1], 32);
    geometry.rotateX(Math.PI / 2);   // three's cylinders lie along y, the config's along z
  }
  const material = new THREE.MeshStandardMaterial({
    color: new THREE.Color(color[0], color[1], color[2]),
    transparent: color[3] < 1, opacity: color[3],
  });
  const mesh = new THREE.Mesh(geometry, material);
  setPose(mesh, [...part.at, ...part.rotation]);
  return mesh;
}

function build3d(info) {
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xdde3ea);
  page.scene = scene;
  for (const body of info.bodies) {
    const group = new THREE.Group();
    group.name = body.name;
    group.userData.kind = body.kind;
    for (const part of body.parts) group.add(partMesh(part, body.color));
    if (body.pose) setPose(group, body.pose);
    group.visible = body.kind === 'fixture';   // objects once their pose is observed
    scene.add(group);
    page.bodies[body.name] = group;
  }
  const steel = new THREE.MeshStandardMaterial({   // flat, both sides: the meshes' normals vary
    color: 0xf2f2f2, metalness: 0.1, roughness: 0.6, flatShading: true, side: THREE.DoubleSide,
  });
  const loader = new OBJLoader();
  for (const m of info.arm) {
    const link = new THREE.Group();
    link.name = m.link;
    scene.add(link);
    page.arm.push(link);
    loader.load('/robot/' + m.mesh, (obj) => {
      obj.traverse((c) => {   // a mesh file's stray line elements are not part of the body
        if (c.isMesh) c.material = steel;
        else if (c.isLine || c.isPoints) c.visible = false;
      });
      setPose(obj, m.origin);
      link.add(obj);
      page.render();
    });
  }
  scene.add(new THREE.HemisphereLight(0xffffff, 0x777777, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  sun.position.set(1, -1, 2);
  scene.add(sun);
  const box = $('canvas');
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    box.textContent = '3D view unavailable in this browser (no WebGL): ' + e.message;
    return;
  }
  page.webgl = true;
  renderer.setSize(box.clientWidth, box.clientHeight);
  box.appendChild(renderer.domElement);
  const camera = new THREE.PerspectiveCamera(40, box.clientWidth / box.clientHeight, 0.01, 20);
  camera.up.set(0, 0, 1);
  camera.position.set(1.55, -1.25, 1.05);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.set(0.35, 0, 0.25);
  controls.update();
  let queued = false;
  page.render = () => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => { queued = false; renderer.render(scene, camera); });
  };
  controls.addEventListener('change', page.render);
  window.addEventListener('resize', () => {
    camera.aspect = box.clientWidth / box.clientHeight;
    camera.updateProjectionMatrix();
    renderer.setSize(box.clientWidth, box.clientHeight);
    page.render();
  });
  page.render();
}

function listObjects(info) {
  for (const body of info.bodies.filter((b) => b.kind === 'object')) {
    const li = el('li', body.name + ': not observed yet');
    li.dataset.object = body.name;
    $('objects').appendChild(li);
  }
}

function showState(s) {
  page.lastState = s;
  fillPose(false);
  for (const [name, pose] of Object.entries(s.objects)) {
    const body = page.bodies[name];
    if (!body) continue;
    setPose(body, pose);
    body.visible = true;
    const li = document.querySelector(`#objects li[data-object="${CSS.escape(name)}"]`);
    if (li) li.textContent = `${name}: ${pose.slice(0, 3).map((v) => v.toFixed(3)).join(' ')} m`;
  }
  s.arm.forEach((pose, i) => { if (page.arm[i]) setPose(page.arm[i], pose); });
  page.render();
}

// -- the GTN ---------------------------------------------------------------------------------
function buildGtn(graph) {
  const svg = $('gtn');
  const layers = {};
  for (const n of graph.nodes) (layers[n.layer] = layers[n.layer] || []).push(n.name);
  const where = {};
  const columns = Object.keys(layers).length;
  const rows = Math.max(...Object.values(layers).map((l) => l.length));
  const dx = 96, dy = 30, w = 76, h = 20;
  for (const [layer, names] of Object.entries(layers)) {
    names.forEach((name, i) => {
      where[name] = { x: 10 + layer * dx, y: 10 + (i + (rows - names.length) / 2) * dy };
    });
  }
  svg.setAttribute('viewBox', `0 0 ${20 + (columns - 1) * dx + w} ${20 + (rows - 1) * dy + h}`);
  for (const e of graph.edges) {
    const a = where[e.from], b = where[e.to];
    const path = document.createElementNS(SVG, 'path');
    const [x1, y1, x2, y2] = [a.x + w, a.y + h / 2, b.x, b.y + h / 2];
    const bend = x2 > x1 ? 0 : 40;   // a back edge goes round
    const curve = `C${x1 + 30},${y1 + bend} ${x2 - 30},${y2 + bend} ${x2},${y2}`;
    path.setAttribute('d', `M${x1},${y1} ${curve}`);
    path.setAttribute('class', 'edge');
    path.dataset.from = e.from;
    path.dataset.to = e.to;
    const title = document.createElementNS(SVG, 'title');
    title.textContent = `${e.from} -> ${e.to}: ${e.plans} training plans`;
    path.appendChild(title);
    svg.appendChild(path);
  }
  for (const n of graph.nodes) {
    const g = document.createElementNS(SVG, 'g');
    g.setAttribute('class', 'node');
    g.dataset.node = n.name;
    const rect = document.createElementNS(SVG, 'rect');
    const box = { x: where[n.name].x, y: where[n.name].y, width: w, height: h, rx: 4 };
    for (const [k, v] of Object.entries(box)) rect.setAttribute(k, v);
    const text = document.createElementNS(SVG, 'text');
    text.setAttribute('x', where[n.name].x + w / 2);
    text.setAttribute('y', where[n.name].y + h / 2);
    text.textContent = n.name;
    g.append(rect, text);
    svg.appendChild(g);
  }
}

function nodeOf(name) {
  return document.querySelector(`#gtn .node[data-node="${CSS.escape(name)}"]`);
}

function setCurrent(name) {
  document.querySelectorAll('#gtn .node.current').forEach((n) => n.classList.remove('current'));
  page.current = name;
  if (name === null) return;
  const node = nodeOf(name);
  if (node) node.classList.add('current', 'done');
  page.highlights.push(name);
}

function setChosen(from, to) {
  document.querySelectorAll('#gtn .edge.chosen').forEach((e) => e.classList.remove('chosen'));
  const edge = [...document.querySelectorAll('#gtn .edge')]
    .find((e) => e.dataset.from === from && e.dataset.to === to);
  if (edge) edge.classList.add('chosen');
}

function showPlan(goal, decisions) {
  if (goal !== page.planGoal) {
    page.planGoal = goal;
    page.plan = [];
    document.querySelectorAll('#gtn .node.done').forEach((n) => n.classList.remove('done'));
  }
  page.plan.push(...decisions.filter((c) => c).map((c) => c.skill));   // null: nothing chosen
  $('plan').replaceChildren(...page.plan.map((s) => el('li', s)));
}

// -- the last decision -----------------------------------------------------------------------
function fmt(x) { return Number(x).toPrecision(3); }

function chosenRows(d, c) {
  if (!c) return [['chosen', 'nothing (no option left)']];
  const free = Object.entries(c.free)
    .map(([k, v]) => `${k} = [${v.map((x) => x.toFixed(3)).join(', ')}]`);
  return [
    ['chosen', `${c.from} -> ${c.skill} (mode ${c.mode})`],
    ['parameters', free.join('; ') || 'none'],
    ['score', `${fmt(c.score)} ${c.score >= d.threshold ? '≥' : '<'} threshold ${d.threshold}`],
  ];
}

function showDecision(message) {
  const d = message.decision, c = d.chosen;
  const box = $('decision');
  const rows = [
    ['goal', d.goal], ['at node', d.node], ...chosenRows(d, c), ['decided by', d.decided_by ?? ''],
  ];
  if (d.recovery) {
    const outcome = d.recovery.recovered ? 'recovered' : 'unrecoverable';
    rows.push(['recovery', `${d.recovery.reason}: ${outcome}`]);
  }
  const table = el('table');
  for (const [k, v] of rows) {
    const tr = el('tr');
    tr.append(el('th', k), el('td', String(v)));
    table.appendChild(tr);
  }
  const alts = el('table');
  alts.appendChild(el('tr'));
  alts.firstChild.append(el('th', 'alternative'), el('th', 'score'));
  for (const a of d.alternatives.slice(0, 6)) {
    const mine = c && a.from === c.from && a.skill === c.skill;
    const tr = el('tr', undefined, mine ? 'chosen' : '');
    tr.append(el('td', `${a.from} -> ${a.skill}`), el('td', fmt(a.score)));
    alts.appendChild(tr);
  }
  box.replaceChildren(table, alts);
  box.dataset.skill = c ? c.skill : '';
  $('explain').textContent = message.lines.join('\n');
  page.chosen = c;
  setChosen(c && c.from, c && c.skill);
}

// -- progress: the skills' expected durations (their TP-HSMMs' mean stays) ----------------------
// scaled by how much longer than their stays the skills finished on this page took
function ratio() {
  return page.took.expected > 0 ? page.took.actual / page.took.expected : 1;
}

function toGoal(now) {
  const r = page.running, c = page.chosen, k = ratio();
  if (!r) return null;
  const left = Math.max(0, k * (page.durations[r.skill] ?? 0) - (now - r.since));
  const next = c && c.skill === r.skill ? c.plan.slice(c.plan.indexOf(c.skill) + 1) : [];
  return { s: left + k * next.reduce((sum, n) => sum + (page.durations[n] ?? 0), 0), next };
}

function showProgress() {
  const r = page.running, now = Date.now() / 1000;
  if (!r) { $('progress').textContent = ''; return; }
  const expected = page.durations[r.skill];
  const goal = toGoal(now);
  $('progress').textContent = `${r.skill}: ${(now - r.since).toFixed(1)} s of ` +
    `${expected === undefined ? '?' : (ratio() * expected).toFixed(1)} s expected; about ` +
    `${goal.s.toFixed(0)} s to the goal (${goal.next.join(' ') || 'no skill'} next, ` +
    `as in the plan of the chosen mode; the stays × ${ratio().toFixed(2)}, as measured here)`;
}
setInterval(showProgress, 250);

function startSkill(e, live) {
  const since = live ? Date.now() / 1000 : e.time;   // live: this page's clock, not the kernel's
  page.running = { skill: e.skill, goal: e.goal, since };
  if (live) {
    page.predictions.push({ goal: e.goal, skill: e.skill, at: since, toGoal: toGoal(since).s });
  }
}

function finishSkill(e) {
  const r = page.running;
  if (!r || r.skill !== e.skill || page.durations[e.skill] === undefined) return;
  page.took.actual += Date.now() / 1000 - r.since;
  page.took.expected += page.durations[e.skill];
}

// -- events, status --------------------------------------------------------------------------
function showEvent(e, live = true) {
  const bits = [new Date(e.time * 1000).toLocaleTimeString(), e.kind];
  for (const k of ['goal', 'skill', 'reason']) if (e[k]) bits.push(String(e[k]));
  if (e.operator) bits.push(`(by ${e.operator})`);
  if (e.kind === 'goal_finished') bits.push(e.reached ? 'reached' : 'NOT reached');
  if (e.latency_ms) bits.push(`latency ${e.latency_ms.total.toFixed(1)} ms`);
  const li = el('li', bits.join(' '));
  li.dataset.kind = e.kind;
  $('events').prepend(li);
  while ($('events').children.length > 60) $('events').lastChild.remove();
  if (e.kind === 'goal_started') { showPlan(e.goal, []); setCurrent('<start>'); }
  if (e.kind === 'skill_started') { setCurrent(e.skill); startSkill(e, live); }
  if (e.kind === 'skill_finished' && live) finishSkill(e);
  if (e.kind === 'goal_finished') { setCurrent(e.reached ? '<end>' : null); page.running = null; }
  if (e.kind === 'error' && /\/cmd\//.test(e.key || '')) {
    say(`the kernel refused it: ${e.reason}`, 'refused');
  }
}

function showStatus(m) {
  const pill = $('status');
  const s = m.status;
  if (!s) {
    pill.textContent = 'kernel not answering';
    pill.className = 'pill down';
  } else {
    const bits = [`kernel ${s.kernel}`, `driver ${s.driver}`];
    if (s.goal) bits.push(`goal ${s.goal}`);
    if (s.skill) bits.push(`skill ${s.skill}`);
    pill.textContent = bits.join(' · ');
    pill.className = `pill ${s.kernel}`;
    pill.dataset.kernel = s.kernel;
  }
}

let counted = 0;
setInterval(() => {
  page.stateRate = counted / 2;
  counted = 0;
  $('rate').textContent = `state ${page.stateRate.toFixed(1)} Hz on this page ` +
    '(down-sampled from the driver\'s control rate)';
}, 2000);

function handle(m) {
  if (m.type === 'state') { counted += 1; showState(m); }
  else if (m.type === 'event') showEvent(m.event);
  else if (m.type === 'explain') {
    showDecision(m);
    showPlan(m.decision.goal, [m.decision.chosen]);
  }
  else if (m.type === 'status') showStatus(m);
  else if (m.type === 'snapshot') {
    $('events').replaceChildren();
    m.events.forEach((e) => showEvent(e, false));
    page.planGoal = null;
    showPlan(m.plan.goal, m.plan.decisions);
    if (m.explain) showDecision(m.explain);
    if (m.status) showStatus(m.status);
    if (m.state) showState(m.state);
  }
}

// -- controls --------------------------------------------------------------------------------
function say(text, kind) {
  const box = $('message');
  box.textContent = text;
  box.className = `message ${kind}`;
}

async function control(action, extra = {}) {
  const token = $('token').value;
  sessionStorage.setItem('skillcell-token', token);
  say(`${action}: sending…`, '');
  try {
    const r = await fetch('/api/control', {
      method: 'POST', body: JSON.stringify({ action, ...extra }),
      headers: { 'Content-Type': 'application/json', 'X-Skillcell-Token': token },
    });
    const answer = await r.json();
    const goal = answer.goal ? `: goal ${answer.goal}` : '';
    if (r.ok) say(`${action} sent as ${answer.operator}${goal}`, 'ok');
    else say(answer.error, 'refused');
  } catch (e) {
    say(`${action} not sent: ${e.message}`, 'refused');
  }
}

function bindControls() {
  $('token').value = sessionStorage.getItem('skillcell-token') || '';
  $('stop').addEventListener('click', () => control('stop', { reason: 'stop on the web page' }));
  $('pause').addEventListener('click', () => control('pause'));
  $('resume').addEventListener('click', () => control('resume'));
  $('goal').addEventListener('click',
    () => control('goal', { problem: Number($('problem').value) }));
  $('goal-pose').addEventListener('click', () => control('goal', { pose: {
    object: $('pose-object').value, stance: $('pose-stance').value,
    x: $('pose-x').valueAsNumber, y: $('pose-y').valueAsNumber, z: $('pose-z').valueAsNumber,
    yaw_deg: $('pose-yaw').valueAsNumber,   // an empty field is NaN: sent as null, refused
  } }));
}

// the pose form: the objects and their stances from the config, the position at first where the
// object is observed; the workspace as the inputs' bounds (the server checks it again)
function buildPoseForm(info) {
  const objects = info.bodies.filter((b) => b.kind === 'object');
  const stances = () => {
    const body = objects.find((b) => b.name === $('pose-object').value);
    $('pose-stance').replaceChildren(...(body ? body.stances : []).map((s) => el('option', s)));
  };
  $('pose-object').replaceChildren(...objects.map((b) => el('option', b.name)));
  $('pose-object').addEventListener('change', () => { stances(); fillPose(true); });
  stances();
  ['x', 'y', 'z'].forEach((axis, i) => {
    $(`pose-${axis}`).min = info.workspace[i][0];
    $(`pose-${axis}`).max = info.workspace[i][1];
  });
}

function fillPose(always) {
  const s = page.lastState, name = $('pose-object').value;
  if (!s || !s.objects[name] || (!always && $('pose-x').value !== '')) return;
  ['x', 'y', 'z'].forEach((axis, i) => {
    $(`pose-${axis}`).value = s.objects[name][i].toFixed(3);
  });
}

// -- watching: a cell whose config says web.watch_token refuses its scene without the token; the
// answer that takes it also sets the cookie the stream and the meshes are then admitted by
function askToken(why) {
  $('watch-why').textContent = why;
  $('watch').hidden = false;
  return new Promise((resolve) => {
    $('watch-go').onclick = () => {
      sessionStorage.setItem('skillcell-token', $('watch-token').value);
      $('watch').hidden = true;
      resolve();
    };
  });
}

async function loadScene() {
  for (;;) {
    const token = sessionStorage.getItem('skillcell-token') || '';
    const r = await fetch('/api/scene', { headers: { 'X-Skillcell-Token': token } });
    if (r.ok) return r.json();
    const answer = await r.json();
    if (r.status !== 403) throw new Error(answer.error);
    page.refusals.push(answer.error);
    await askToken(answer.error);
  }
}

async function main() {
  const info = await loadScene();
  $('cell').textContent = info.cell;
  document.title = `${info.cell} · skillcell web`;
  $('cell').title = `${info.description} (commands as ${info.operator})`;
  page.durations = info.durations;
  build3d(info);
  buildGtn(info.gtn);
  listObjects(info);
  buildPoseForm(info);
  bindControls();
  const stream = new EventSource('/api/stream');
  stream.onmessage = (m) => handle(JSON.parse(m.data));
  stream.onerror = () => { $('status').textContent = 'reconnecting to the page server'; };
  page.ready = true;
}

main();
