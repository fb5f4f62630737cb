// home.js: the home page: lists the server's textures newest first (with a
// thumbnail relit from above, paged with the API's cursors), and uploads a
// dropped or chosen capture archive with POST /v1/textures, following its
// fit job's Server-Sent Events until the texture is ready or failed.

import { bytesText, errorOf, followJob, textures } from "./api.js";

const PAGE = 24;
const list = document.getElementById("textures");
const empty = document.getElementById("empty");
const listError = document.getElementById("list-error");
const newer = document.getElementById("newer");
const older = document.getElementById("older");
const uploads = document.getElementById("uploads");
const tokenInput = document.getElementById("token");

// cursors[i] is the cursor of page i (null for the first)
const cursors = [null];
let page = 0;
let nextCursor = null;

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function card(t) {
  const thumb = el("div", { class: "thumb" });
  if (t.state === "ready") {
    const img = el("img", {
      alt: `${t.name}, relit from above`,
      loading: "lazy",
      src: `/v1/textures/${t.id}/relight?light=0,0,1&width=200&format=jpeg&quality=85`,
    });
    thumb.append(img);
  } else {
    thumb.append(t.state === "failed" ? "fit failed" : "fitting…");
  }
  const size = t.width ? `${t.width} × ${t.height}` : "";
  const facts = [size, t.bits ? `${t.bits}-bit` : "", bytesText(t.archive_bytes)].filter(Boolean).join(" · ");
  const meta = el(
    "div",
    { class: "meta" },
    el("div", { class: "name", title: t.name }, t.name || t.id),
    el("div", { class: "facts" }, el("span", { class: `state ${t.state}` }, t.state), " ", facts),
    el("div", { class: "facts" }, new Date(t.created).toLocaleString()),
  );
  const a = el("a", { class: "card", href: `/view/${t.id}`, "data-texture": t.id, "data-state": t.state }, thumb, meta);
  return a;
}

async function load() {
  listError.hidden = true;
  try {
    const body = await textures(PAGE, cursors[page]);
    list.replaceChildren(...body.textures.map(card));
    nextCursor = body.next_cursor;
    empty.hidden = body.textures.length > 0 || page > 0;
    newer.disabled = page === 0;
    older.disabled = !nextCursor;
  } catch (e) {
    listError.textContent = `The texture list could not be read: ${e.message}`;
    listError.hidden = false;
  }
}

newer.addEventListener("click", () => {
  if (page > 0) {
    page -= 1;
    load();
  }
});
older.addEventListener("click", () => {
  if (nextCursor) {
    cursors[page + 1] = nextCursor;
    page += 1;
    load();
  }
});

// --- uploads ---

function uploadRow(name) {
  const status = el("span", { class: "status" }, "uploading…");
  const bar = el("progress", { max: "1", value: "0" });
  const link = el("span");
  const row = el("div", { class: "upload" }, el("div", {}, el("strong", {}, name), " ", status), bar, link);
  uploads.prepend(row);
  return { row, status, bar, link };
}

/** POST the file with progress (XMLHttpRequest: fetch has no upload progress). */
function post(file, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    const q = new URLSearchParams({ name: file.name.replace(/\.(zip|tar|tgz|tar\.gz)$/i, "") });
    xhr.open("POST", `/v1/textures?${q}`);
    xhr.setRequestHeader("Content-Type", "application/octet-stream");
    const token = tokenInput.value.trim();
    if (token) xhr.setRequestHeader("Authorization", `Bearer ${token}`);
    xhr.upload.onprogress = (e) => e.lengthComputable && onProgress(e.loaded / e.total);
    xhr.onload = async () => {
      if (xhr.status === 200 || xhr.status === 202) {
        resolve(JSON.parse(xhr.responseText));
      } else {
        reject(await errorOf(new Response(xhr.responseText, { status: xhr.status, statusText: xhr.statusText })));
      }
    };
    xhr.onerror = () => reject(new Error("the upload failed (connection lost)"));
    xhr.send(file);
  });
}

async function upload(file) {
  const ui = uploadRow(file.name);
  ui.row.dataset.state = "uploading";
  try {
    const ids = await post(file, (f) => {
      ui.bar.value = f;
    });
    ui.row.dataset.texture = ids.texture_id;
    ui.status.textContent = "queued";
    ui.bar.value = 0;
    await load();
    const job = await followJob(ids.job_id, (j) => {
      ui.status.textContent = j.state === "running" ? `${j.stage || "fitting"} ${Math.round(j.progress * 100)}%` : j.state;
      ui.bar.value = j.progress || 0;
    });
    if (job.state === "succeeded") {
      ui.status.textContent = "ready";
      ui.status.className = "status ready";
      ui.row.dataset.state = "ready";
      ui.bar.value = 1;
      ui.link.replaceChildren(el("a", { href: `/view/${ids.texture_id}` }, "Open viewer"));
    } else {
      throw new Error(job.error ? job.error.message : "the fit failed");
    }
  } catch (e) {
    ui.status.textContent = `failed: ${e.message}`;
    ui.status.className = "status failed";
    ui.row.dataset.state = "failed";
  }
  await load();
}

const drop = document.getElementById("drop");
const fileInput = document.getElementById("file");
drop.addEventListener("dragover", (e) => {
  e.preventDefault();
  drop.classList.add("over");
});
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", (e) => {
  e.preventDefault();
  drop.classList.remove("over");
  for (const f of e.dataTransfer.files) upload(f);
});
fileInput.addEventListener("change", () => {
  for (const f of fileInput.files) upload(f);
  fileInput.value = "";
});

load();
