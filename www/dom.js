// Small DOM helpers every page module uses: element lookup, the floating messages, file download
// and upload. It imports nothing, so any module may import it without forming a cycle.

export const $ = (id) => document.getElementById(id);

export const errorText = (err) => (err && err.message) || String(err);

export function notify(text, kind = 'info', ttl = kind === 'error' ? 0 : 5000) {
  const box = document.createElement('div');
  box.className = `message ${kind}`;
  box.setAttribute('data-kind', kind);
  const span = document.createElement('span');
  span.textContent = text;
  const close = document.createElement('button');
  close.textContent = '×';
  close.setAttribute('aria-label', 'dismiss');
  close.onclick = () => box.remove();
  box.append(span, close);
  $('messages').append(box);
  if (ttl) setTimeout(() => box.remove(), ttl);
  return box;
}

export function download(bytes, name) {
  const url = URL.createObjectURL(new Blob([bytes], { type: 'application/octet-stream' }));
  const a = document.createElement('a');
  a.href = url;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

export async function readFile(input) {
  const file = input.files && input.files[0];
  input.value = '';
  if (!file) return null;
  return { name: file.name, bytes: new Uint8Array(await file.arrayBuffer()) };
}

export function plural(n, word) { return `${n} ${word}${n === 1 ? '' : 's'}`; }
