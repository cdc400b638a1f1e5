// Calls to /v1 from the page: the API key (asked for on a 401, kept in sessionStorage, sent as a
// bearer header) and errors as people read them: the server's code and message.

const KEY = "handsplice.apiKey";

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

async function errorOf(response) {
  let body = {};
  try {
    body = await response.json();
  } catch {
    // not JSON: a proxy's page, say; the status line is all there is
  }
  const message = body.message || body.detail || response.statusText || "request failed";
  return new ApiError(response.status, body.code || `http_${response.status}`, message);
}

// Shows the key dialog; resolves with the key typed, or null when the person cancels.
function askForKey(why) {
  const dialog = document.getElementById("key-dialog");
  const input = dialog.querySelector("input");
  dialog.querySelector(".why").textContent = why;
  input.value = "";
  dialog.returnValue = "";
  dialog.showModal();
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok" && input.value.trim() ? input.value.trim() : null),
                            { once: true });
  });
}

// fetch() for the API: adds the key, asks for one on 401 and retries, throws ApiError on 4xx/5xx.
export async function api(path, options = {}) {
  for (;;) {
    const headers = new Headers(options.headers || {});
    const key = sessionStorage.getItem(KEY);
    if (key) headers.set("Authorization", `Bearer ${key}`);
    const response = await fetch(path, { ...options, headers });
    if (response.status !== 401) {
      if (!response.ok) throw await errorOf(response);
      return response;
    }
    const err = await errorOf(response);
    const typed = await askForKey(key ? `That key was refused (${err.code}: ${err.message}).`
                                      : "This service needs an API key.");
    if (typed === null) throw err;
    sessionStorage.setItem(KEY, typed);
  }
}

export async function apiJson(path, options) {
  return (await api(path, options)).json();
}

export function forgetKey() {
  sessionStorage.removeItem(KEY);
}

// Puts an error where the person looks: "code: message" (never a stack trace).
export function showError(element, err) {
  element.hidden = false;
  element.replaceChildren();
  const code = document.createElement("code");
  code.textContent = err.code || "page_error";
  element.append(code, ` ${err.message}`);
}

export function clearError(element) {
  element.hidden = true;
  element.replaceChildren();
}

// "3 min ago" from an ISO time.
export function age(iso) {
  const s = Math.max(0, (Date.now() - Date.parse(iso)) / 1000);
  if (s < 60) return `${Math.round(s)} s ago`;
  if (s < 3600) return `${Math.round(s / 60)} min ago`;
  if (s < 86400) return `${Math.round(s / 3600)} h ago`;
  return `${Math.round(s / 86400)} d ago`;
}

export function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === "class") node.className = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node[k] = v;
  }
  node.append(...children.filter((c) => c !== null && c !== undefined));
  return node;
}

// A download link that works when the service needs a key too (a plain link sends no bearer header).
export function downloadLink(href, text) {
  const link = el("a", { href }, text);
  link.addEventListener("click", async (e) => {
    e.preventDefault();
    try {
      const response = await api(href);
      const named = /filename="([^"]+)"/.exec(response.headers.get("content-disposition") || "");
      const url = URL.createObjectURL(await response.blob());
      el("a", { href: url, download: named ? named[1] : href.split("/").pop() }).click();
      setTimeout(() => URL.revokeObjectURL(url), 10_000);
    } catch (err) {
      showError(document.getElementById("error"), err);
    }
  });
  return link;
}
