-- wrk script of `relume bench serve` (src/bench/serve.rs): the external load
-- generator. Each request is the next number i of one sequence shared out
-- between wrk's threads (thread t takes i = t, t + threads, ...), so no two
-- requests of a run repeat a (tile, light) unless the phase asks for it. The
-- light of number i is the benchmark's `light_number` (golden-angle azimuths,
-- elevations 25°..75°), by the same formula (Lua's float modulo may differ
-- from Rust's in the last bits, which only moves a light by far less than
-- the printed 10⁻⁶ degrees' worth of distinctness that matters here).
--
--   wrk -t T -c C -d S -s relit.lua http://host:port -- KIND TEXTURE TILES_ACROSS QUALITY LIGHT0 REPEAT LIMIT WIDTH THREADS
-- KIND: tile (level-0 relit.jpg tiles, tile i mod TILES_ACROSS²) or preview
-- (relight?width=WIDTH); LIGHT0: the first light number; REPEAT: 0 for a new
-- light each request, else the light cycles through REPEAT lights, changing
-- once per full pass over the tiles; LIMIT: stop after this many requests in
-- all (0: no limit); THREADS: wrk's -t (the stride of the sequence). At the end one JSON line starting `RELUME_WRK ` reports
-- requests, non-2xx and socket errors, and latency percentiles in µs.

local next_id = 0

function setup(thread)
  thread:set("id", next_id)
  next_id = next_id + 1
end

function init(args)
  kind = args[1]
  texture = args[2]
  across = tonumber(args[3])
  quality = args[4]
  light0 = tonumber(args[5])
  repeat_lights = tonumber(args[6])
  limit = tonumber(args[7])
  width = args[8]
  stride = tonumber(args[9])
  i = tonumber(wrk.thread:get("id"))
  sent = 0
end

local function light_number(n)
  local az = (n * 137.50776405003785) % 360.0
  local el = 25.0 + 50.0 * ((n * 0.618033988749895) % 1.0)
  return string.format("%.6f:%.6f", az, el)
end

function request()
  local n = i
  i = i + stride
  sent = sent + 1
  local tiles = across * across
  local light
  if repeat_lights > 0 then
    light = light_number(light0 + math.floor(n / tiles) % repeat_lights)
  else
    light = light_number(light0 + n)
  end
  local path
  if kind == "preview" then
    path = string.format("/v1/textures/%s/relight?light=%s&width=%s&format=jpeg&quality=%s",
      texture, light, width, quality)
  else
    local t = n % tiles
    path = string.format("/v1/textures/%s/tiles/0/%d/%d/relit.jpg?light=%s&quality=%s",
      texture, t % across, math.floor(t / across), light, quality)
  end
  return wrk.format("GET", path)
end

function response(status, headers, body)
  if limit > 0 and sent >= math.ceil(limit / stride) then
    wrk.thread:stop()
  end
end

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    'RELUME_WRK {"requests":%d,"duration_us":%d,"status_errors":%d,"socket_errors":%d,"p50_us":%d,"p99_us":%d}\n',
    summary.requests, summary.duration, e.status, e.connect + e.read + e.write + e.timeout,
    latency:percentile(50), latency:percentile(99)))
end
