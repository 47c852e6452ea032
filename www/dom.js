// Small DOM helpers every page module uses: element lookup, the floating messages, file download
// and upload, and the one text of an error that messages and notices show. It imports nothing, so
// any module may import it without forming a cycle, and it touches the document only when called,
// so the workers import errorText from here too.

export const $ = (id) => document.getElementById(id);

// What a thrown value says: an Error's (or the module's JsError's) message, else the value itself.
export const errorText = (err) => (err && err.message) || String(err);

// At most MAX_SHOWN rows of messages at once, in the band of the page's header (which keeps that
// room free), so that none covers a control: the newest messages, and once there are more, one
// row that counts the earlier ones (its "show" lists them until pressed again). A message equal to
// one still on screen is not added again: that one counts the repeats and comes to the front.
const MAX_SHOWN = 3;

function messageBox() { return $('messages'); }

function layoutMessages() {
  const box = messageBox();
  const all = [...box.querySelectorAll(':scope > .message:not(.more)')];
  let more = box.querySelector(':scope > .message.more');
  const expanded = box.classList.contains('expanded');
  const collapsed = all.length > MAX_SHOWN ? all.length - (MAX_SHOWN - 1) : 0;
  all.forEach((m, i) => { m.hidden = !expanded && i < collapsed; });
  if (!collapsed) {
    if (more) more.remove();
    box.classList.remove('expanded');
    return;
  }
  if (!more) {
    more = document.createElement('div');
    more.className = 'message more';
    const text = document.createElement('span');
    const show = document.createElement('button');
    show.className = 'show';
    show.onclick = () => { box.classList.toggle('expanded'); layoutMessages(); };
    const drop = document.createElement('button');
    drop.textContent = '×';
    drop.setAttribute('aria-label', 'dismiss the earlier messages');
    drop.onclick = () => {
      const old = [...box.querySelectorAll(':scope > .message:not(.more)')];
      old.slice(0, old.length - (MAX_SHOWN - 1)).forEach((m) => m.remove());
      box.classList.remove('expanded');
      layoutMessages();
    };
    more.append(text, show, drop);
  }
  box.prepend(more);
  more.dataset.count = String(collapsed);
  more.querySelector('span').textContent = `${collapsed} earlier message${collapsed === 1 ? '' : 's'}`;
  more.querySelector('.show').textContent = expanded ? 'hide' : 'show';
}

export function notify(text, kind = 'info', ttl = kind === 'error' ? 0 : 5000) {
  const list = messageBox();
  const same = [...list.querySelectorAll(':scope > .message:not(.more)')].find((m) => m.dataset.kind === kind && m.dataset.text === text);
  if (same) {
    const repeats = Number(same.dataset.repeats || 1) + 1;
    same.dataset.repeats = String(repeats);
    same.querySelector('span').textContent = `${text} (×${repeats})`;
    list.append(same);
    layoutMessages();
    return same;
  }
  const box = document.createElement('div');
  box.className = `message ${kind}`;
  box.setAttribute('data-kind', kind);
  box.dataset.text = text;
  const span = document.createElement('span');
  span.textContent = text;
  span.title = text;
  // A long message shows its first line; a click shows it whole.
  span.onclick = () => box.classList.toggle('open');
  const close = document.createElement('button');
  close.textContent = '×';
  close.setAttribute('aria-label', 'dismiss');
  const remove = () => { box.remove(); layoutMessages(); };
  close.onclick = remove;
  box.append(span, close);
  list.append(box);
  layoutMessages();
  if (ttl) setTimeout(remove, ttl);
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
