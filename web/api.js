// api.js: the few calls the pages make to relume's HTTP API (docs in
// src/http/README.md), with API errors turned into exceptions that carry the
// stable error code and the server's message.

/**
 * The signed-link part of this page's address (`exp`, `sig`; see
 * `relume share`), to pass on to every fetch of the texture's data, so that a
 * shared viewer link works without a token. Empty when the page has none.
 */
export function linkQuery(search = typeof location === "undefined" ? "" : location.search) {
  const page = new URLSearchParams(search);
  const q = new URLSearchParams();
  for (const name of ["exp", "sig"]) {
    if (page.has(name)) q.set(name, page.get(name));
  }
  return q.toString();
}

/** `url` with the page's signed-link query appended (unchanged without one). */
export function withLink(url) {
  const q = linkQuery();
  if (!q) return url;
  return `${url}${url.includes("?") ? "&" : "?"}${q}`;
}

/** An error answer of the API: `{"error":{"code","message"}}`. */
export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

/** Turns a non-2xx response into an ApiError (reading its JSON body if any). */
export async function errorOf(response) {
  let code = `http_${response.status}`;
  let message = `${response.status} ${response.statusText}`;
  try {
    const body = await response.json();
    if (body && body.error) {
      code = body.error.code || code;
      message = body.error.message || message;
    }
  } catch (_) {
    // not JSON: keep the status line
  }
  return new ApiError(response.status, code, message);
}

/** GET a JSON document; throws ApiError on an error status. */
export async function getJSON(url) {
  const response = await fetch(url, { headers: { Accept: "application/json" } });
  if (!response.ok) throw await errorOf(response);
  return response.json();
}

/** The texture's manifest and state (`GET /v1/textures/{id}`). */
export function texture(id) {
  return getJSON(withLink(`/v1/textures/${encodeURIComponent(id)}`));
}

/** One page of the texture list, newest first. */
export function textures(limit, cursor) {
  const q = new URLSearchParams({ limit: String(limit) });
  if (cursor) q.set("cursor", cursor);
  return getJSON(`/v1/textures?${q}`);
}

/**
 * Follows a job's Server-Sent Events until it ends; `onJob` sees every job
 * state. Resolves with the final job.
 */
export function followJob(jobId, onJob) {
  return new Promise((resolve, reject) => {
    const source = new EventSource(`/v1/jobs/${encodeURIComponent(jobId)}/events`);
    source.addEventListener("job", (event) => {
      const job = JSON.parse(event.data);
      onJob(job);
      if (job.state === "succeeded" || job.state === "failed") {
        source.close();
        resolve(job);
      }
    });
    source.addEventListener("error", (event) => {
      // a named "error" event from the server carries JSON; a connection
      // error has no data (EventSource would reconnect: stop instead)
      source.close();
      let message = "the job's event stream broke off";
      try {
        if (event.data) message = JSON.parse(event.data).error.message;
      } catch (_) {
        // keep the generic message
      }
      reject(new ApiError(0, "events_failed", message));
    });
  });
}

/** Human size of a byte count. */
export function bytesText(n) {
  if (n == null) return "";
  const units = ["B", "KiB", "MiB", "GiB", "TiB"];
  let i = 0;
  let v = n;
  while (v >= 1024 && i < units.length - 1) {
    v /= 1024;
    i += 1;
  }
  return `${v < 10 && i > 0 ? v.toFixed(1) : Math.round(v)} ${units[i]}`;
}
