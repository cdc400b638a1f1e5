// /ui/: the jobs, newest first, filtered by status; refreshes while any is queued or running.
import { age, apiJson, clearError, el, showError } from "./api.js";

const PAGE = 50;
const params = new URLSearchParams(location.search);
const state = { status: params.get("status") || "", offset: Number(params.get("offset")) || 0 };
const form = document.getElementById("filter");
const errorBox = document.getElementById("error");
let timer = null;

function metadataText(metadata) {
  return Object.entries(metadata || {}).map(([k, v]) => `${k}=${typeof v === "string" ? v : JSON.stringify(v)}`).join(" ");
}

function statusCell(job) {
  const text = job.status === "running" && job.progress != null
    ? `running · ${job.stage || ""} ${Math.round(job.progress * 100)}%` : job.status;
  const cell = el("td", {}, el("span", { class: `status ${job.status}` }, text));
  if (job.error) cell.append(el("div", { class: "small" }, el("code", {}, job.error.code), ` ${job.error.message}`));
  return cell;
}

function row(job) {
  const c = job.constraints || {};
  const n = (c.pairs || []).length + (c.regions || []).length;
  const link = el("a", { href: `/ui/jobs/${encodeURIComponent(job.id)}` }, job.id.slice(0, 8));
  const jobCell = el("td", {}, link);
  if (job.parent_job) jobCell.append(el("div", { class: "small" }, "from ", el("a", { href: `/ui/jobs/${job.parent_job}` }, job.parent_job.slice(0, 8))));
  return el("tr", { dataset: { id: job.id, status: job.status } },
    el("td", { title: job.created_at }, age(job.created_at)),
    statusCell(job),
    el("td", {}, job.body.filename),
    el("td", {}, job.hand.filename),
    el("td", { class: "small" }, metadataText(job.metadata)),
    el("td", {}, n ? String(n) : ""),
    jobCell);
}

async function load() {
  clearTimeout(timer);
  const query = new URLSearchParams({ limit: PAGE, offset: state.offset });
  if (state.status) query.set("status", state.status);
  try {
    const page = await apiJson(`/v1/jobs?${query}`);
    clearError(errorBox);
    document.querySelector("#jobs tbody").replaceChildren(...page.jobs.map(row));
    document.getElementById("empty").hidden = page.total > 0;
    document.getElementById("count").textContent = page.total
      ? `${page.offset + 1}–${page.offset + page.jobs.length} of ${page.total}` : "";
    document.getElementById("prev").disabled = !page.links.prev;
    document.getElementById("next").disabled = !page.links.next;
    if (page.jobs.some((j) => j.status === "queued" || j.status === "running")) timer = setTimeout(load, 2000);
  } catch (err) {
    showError(errorBox, err);
  }
}

function go(change) {
  Object.assign(state, change);
  const query = new URLSearchParams();
  if (state.status) query.set("status", state.status);
  if (state.offset) query.set("offset", state.offset);
  history.replaceState(null, "", `/ui/${query.size ? "?" + query : ""}`);
  load();
}

form.status.value = state.status;
form.status.addEventListener("change", () => go({ status: form.status.value, offset: 0 }));
document.getElementById("prev").addEventListener("click", () => go({ offset: Math.max(0, state.offset - PAGE) }));
document.getElementById("next").addEventListener("click", () => go({ offset: state.offset + PAGE }));
load();
