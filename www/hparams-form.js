// The hyperparameter form of one agent, generated from its registry entry (wasm
// `Agent.registry()`): one field per hyperparameter, with the entry's doc as help line and
// tooltip, its type choosing the input and its bounds as hints. The agent's own validation in
// wasm judges the values; this file only turns text into numbers, lists and choices.

// Nested settings (GAIL's `ppo` block) have dotted names, e.g. `ppo.gamma`.
export const valueAt = (obj, name) => name.split('.').reduce((node, key) => (node == null ? undefined : node[key]), obj);

function bounds(p) {
  const lo = p.min === null || p.min === undefined ? null : `${p.min_exclusive ? '>' : '≥'} ${p.min}`;
  const hi = p.max === null || p.max === undefined ? null : `≤ ${p.max}`;
  return [lo, hi].filter(Boolean).join(', ');
}

function input(p, value) {
  if (p.type === 'bool') {
    const el = document.createElement('input');
    el.type = 'checkbox';
    el.checked = !!value;
    return el;
  }
  if (p.type === 'choice') {
    const el = document.createElement('select');
    el.replaceChildren(...p.choices.map((c) => new Option(c, c)));
    el.value = value;
    return el;
  }
  const el = document.createElement('input');
  el.type = 'text';
  el.inputMode = p.type === 'layers' ? 'text' : 'decimal';
  const off = value === null || value === undefined;
  el.value = off ? '' : Array.isArray(value) ? value.join(', ') : String(value);
  if (p.type === 'optional_float') el.placeholder = 'off';
  return el;
}

// Fills `container` with the fields of `agent` (a registry entry); `onChange` runs on every edit.
export function buildForm(container, agent, onChange) {
  container.replaceChildren(...agent.params.map((p) => {
    const row = document.createElement('div');
    row.className = 'field';
    row.dataset.name = p.name;
    const label = document.createElement('label');
    label.textContent = p.name;
    label.htmlFor = `hp-${p.name}`;
    const el = input(p, valueAt(agent.defaults, p.name));
    el.id = `hp-${p.name}`;
    el.name = p.name;
    el.dataset.kind = p.type;
    const range = bounds(p);
    el.title = range ? `${p.doc} (${range})` : p.doc;
    label.title = el.title;
    el.oninput = el.onchange = onChange;
    const doc = document.createElement('div');
    doc.className = 'doc';
    doc.textContent = range ? `${p.doc} · ${range}` : p.doc;
    const err = document.createElement('div');
    err.className = 'error';
    err.hidden = true;
    row.append(label, el, doc, err);
    return row;
  }));
}

// Reads the form into a config object; a value that is not even a number is reported as a
// [name, message] problem.
export function readForm(container) {
  const flat = {};
  const problems = [];
  for (const el of container.querySelectorAll('input, select')) {
    const name = el.name;
    const text = el.value.trim();
    switch (el.dataset.kind) {
      case 'bool': flat[name] = el.checked; break;
      case 'int':
      case 'float': {
        const v = text === '' ? NaN : Number(text);
        if (!Number.isFinite(v)) problems.push([name, `"${el.value}" is not a number`]);
        flat[name] = v;
        break;
      }
      case 'optional_float': {
        if (text === '') { flat[name] = null; break; }
        const v = Number(text);
        if (!Number.isFinite(v)) problems.push([name, `"${el.value}" is not a number (leave empty for off)`]);
        flat[name] = v;
        break;
      }
      case 'layers': {
        const parts = el.value.split(/[\s,]+/).filter(Boolean).map(Number);
        if (parts.some((v) => !Number.isInteger(v))) problems.push([name, 'expected whole numbers separated by commas']);
        flat[name] = parts;
        break;
      }
      default: flat[name] = el.value;
    }
  }
  return { config: unflatten(flat), problems };
}

function unflatten(flat) {
  const out = {};
  for (const [name, value] of Object.entries(flat)) {
    const parts = name.split('.');
    let node = out;
    for (const p of parts.slice(0, -1)) node = node[p] = node[p] || {};
    node[parts[parts.length - 1]] = value;
  }
  return out;
}
