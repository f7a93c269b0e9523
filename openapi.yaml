openapi: 3.1.0
info:
  title: LightSplat query server
  version: 0.1.0
  description: |
    Upload a 3D Gaussian Splatting scene with its cameras and LangSplat-style SAM masks + CLIP
    features; the server distills it (LightSplat, training-free) through a job queue and answers
    text queries from memory. Every error is `{"error": {"code", "message"}}`, the frameworks'
    own included: a request target over 16 KiB is a 414 `uri_too_long`, more than 100 header
    fields or 64 KiB of them a 431 `headers_too_large`, a request past `--request-timeout` a 408
    `timeout` (only heads past hyper's own buffers, ~400 KiB, or that are not HTTP at all get
    hyper's bodiless 400/414/431 before the server sees them). When the server
    runs with `--api-key-file`, every route but /healthz and /readyz needs
    `Authorization: Bearer <key>`. Outside this document, the server also answers the web
    viewer: `/` and `/scenes/{id}/view` (the page) and `/assets/...` (its files), without a
    key (they hold no data; the page asks for the key and sends it to these routes).
    Whole-scene work (edits, exports, segment, RGB renders and overlay PNGs, the first
    `.splat`, the first camera load) runs 2 at once with up to 16 running or waiting, past
    which it is a 429 `busy` with Retry-After; work whose client has gone stops at its next
    checkpoint and deletes its output. Limits past which a request is refused, naming the
    limit: `--max-classes` (256) classes per segment or labelled export (413),
    `--max-kept-edits` (32) kept edits per scene (422 `too_many_edits`) and
    `--max-kept-edit-bytes` (16 GiB) of their PLYs (413), 256 distance tests per Gaussian for
    a dilation (422 `invalid_edit`). A scene or edit deleted while a request reads it is a
    404 to that request; no 5xx message names a server path. File downloads take RFC 9110
    ranges: a suffix longer than the file is the whole file (206), an If-Range other than the
    file's Last-Modified is a 200.
    In the distributed mode (`serve --nats`, docs/distributed.md) a write that cannot reach
    NATS, or a field that must be downloaded while it is down, is a 503 `store_unavailable`
    with Retry-After; a cancel there writes `canceled` at once.
servers:
  - url: http://127.0.0.1:7878
security:
  - bearer: []
paths:
  /healthz:
    get:
      summary: Liveness
      security: []
      responses:
        "200":
          description: The process is up.
          content:
            application/json:
              schema:
                type: object
                properties:
                  status: {type: string, const: ok}
  /readyz:
    get:
      summary: Readiness (data directory loaded, not shutting down, the shared store connected), backend and text encoder
      description: 503 `shutting_down` after SIGTERM; in the distributed mode 503 `store_unavailable` (Retry-After) while NATS is not connected (the replica still answers its resident scenes, but refuses every write).
      security: []
      responses:
        "200":
          description: Ready.
          content:
            application/json:
              schema:
                type: object
                properties:
                  status: {type: string, const: ready}
                  backend: {type: string}
                  text_encoder:
                    type: object
                    properties:
                      available: {type: boolean}
                      models:
                        type: array
                        description: The encoders queries can name with model=NAME; the first is the default.
                        items:
                          type: object
                          properties:
                            name: {type: string}
                            dim: {type: integer}
                      error: {type: string, description: "When not available: why. On a server with an API key, the cause (which names the model file) is given only with the key; without it, a sentence pointing to the log."}
                      error: {type: string}
                  preprocess:
                    type: object
                    description: "Uploads of photos without language_features/ (see POST /scenes, preprocess=): the SAM the server found (serve --sam, LIGHTSPLAT_SAM or the best installed one), the backend asked for, and once the first such job opened the models, where they run and the CLIP image tower."
                    properties:
                      available: {type: boolean}
                      sam: {type: string}
                      masks_per_prompt: {type: integer}
                      backend: {type: string, enum: [auto, cpu, gpu]}
                      execution_provider: {type: [string, "null"], description: "cpu or cuda; null until the first preprocess job opened the sessions."}
                      clip_image: {type: [string, "null"]}
                      points_per_side: {type: integer}
                      crop_layers: {type: integer}
                      error: {type: string, description: "When not available: why (uploads without language features are then a 422 preprocess_unavailable). With an API key, the cause only with the key."}
                  queue:
                    type: object
                    properties:
                      waiting: {type: integer}
                      capacity: {type: integer}
                  store:
                    type: object
                    description: "Where scenes are kept: the data directory, or (serve --nats) NATS JetStream, and whether it is reachable now (while it is not, writes are 503 store_unavailable and resident scenes keep answering)."
                    properties:
                      kind: {type: string, enum: [local, nats]}
                      available: {type: boolean}
        "503": {$ref: "#/components/responses/Error"}
  /metrics:
    get:
      summary: Prometheus metrics
      description: |
        lightsplat_queue_depth, lightsplat_queue_capacity, lightsplat_scenes{state},
        lightsplat_resident_bytes, lightsplat_resident_gaussians, lightsplat_whole_scene_work_running,
        lightsplat_whole_scene_work_pending,
        lightsplat_jobs_finished_total{outcome}, lightsplat_uploads_total{result},
        lightsplat_job_seconds (histogram), lightsplat_query_seconds{kind} (histogram),
        lightsplat_field_loads_total, lightsplat_field_evictions_total,
        lightsplat_render_data_loads_total, lightsplat_rgb_renders_total,
        lightsplat_orphans_removed_total{kind}, lightsplat_orphan_bytes_removed_total,
        lightsplat_field_load_seconds (histogram).
      responses:
        "200":
          description: Prometheus text exposition format 0.0.4.
          content:
            text/plain:
              schema: {type: string}
        "401": {$ref: "#/components/responses/Error"}
  /openapi.yaml:
    get:
      summary: This document
      responses:
        "200":
          description: OpenAPI 3.1 YAML.
          content:
            application/yaml:
              schema: {type: string}
        "401": {$ref: "#/components/responses/Error"}
  /scenes:
    get:
      summary: List scenes
      responses:
        "200":
          description: Every scene, oldest first.
          content:
            application/json:
              schema:
                type: object
                properties:
                  scenes:
                    type: array
                    items: {$ref: "#/components/schemas/Scene"}
        "401": {$ref: "#/components/responses/Error"}
    post:
      summary: Upload a scene and queue its distillation
      description: |
        The body is a tar, tar.gz or zip archive (or the file part of a multipart/form-data
        form, as `curl -F scene=@room.tgz` sends it) holding the scene in either layout:
        one merged folder (point_cloud.ply or point_cloud/iteration_N/point_cloud.ply,
        cameras.json or sparse/0, language_features/<image>_s.npy + _f.npy), or the two folders
        LangSplat and 3DGS write side by side — a data folder (sparse/0/, language_features/)
        and a model folder (point_cloud/iteration_N/point_cloud.ply, the highest N is taken;
        cameras.json) — each found by what it holds, under any wrapping folders.
        `scripts/pack-scene.sh DATA MODEL OUT.tar.gz` packs only what is needed. Entries must
        be plain files or directories with relative paths inside the archive (no `..`, no
        absolute paths, no links or devices); the entry count and unpacked size are bounded.
        The scene is checked (headers of every file, camera/feature join) and staged on disk
        before the 202 is sent. Error messages name files relative to the upload.
        An upload without language_features/ but with its photos (the data folder's images/,
        PNG or JPEG, one per camera) is accepted on a server that has a SAM model (/readyz
        says preprocess.available): its job first runs a `preprocess` stage (SAM masks and
        CLIP features per photo, as LangSplat's preprocess.py; views_done/views_total count
        photos meanwhile), writes the features into the stored scene and then distills. The
        PLY header, the photos' readability, the cameras' photos and the photos' size
        (--max-view-pixels after LangSplat's 1080-pixel rule) are checked before the 202.
      parameters:
        - {name: name, in: query, schema: {type: string, maxLength: 256}, description: "Display name (default the archive's top folder); at most 256 characters, no control characters (else 400)."}
        - {name: preprocess, in: query, schema: {type: string, enum: [auto, always, never]}, description: "auto (default): preprocess the photos only when the upload has no language_features/; always: preprocess even so (the uploaded features are replaced); never: an upload without features is a 400. Without a SAM model on the server, preprocessing is a 422 preprocess_unavailable."}
        - {name: preset, in: query, schema: {type: string, enum: [lerf, scannet, dl3dv]}, description: Distillation preset (default lerf).}
        - {name: contrib, in: query, schema: {type: number}, description: τ_contrib override.}
        - {name: noise, in: query, schema: {type: integer}, description: τ_noise override.}
        - {name: iou, in: query, schema: {type: number}, description: τ_IoU override.}
        - {name: feat, in: query, schema: {type: number}, description: τ_feat override.}
        - {name: level, in: query, schema: {type: integer, minimum: 0, maximum: 3}, description: LangSplat mask level (default 3).}
        - {name: thresholds, in: query, schema: {type: string, enum: [preset, auto]}, description: "preset (default): the preset's contrib and noise as they are; auto: both derived from the scene's density by a probe of three views (see docs/thresholds.md). auto with contrib or noise is a 400."}
        - {name: method, in: query, schema: {type: string, enum: [paper, refined]}, description: "paper (default): LightSplat as published; refined: with the refinements past it (composite, merge, features, whole; covis and coverage by with=; see docs/refined-method.md and docs/whole-objects.md)."}
        - {name: with, in: query, schema: {type: string}, description: "Comma-separated refinements to switch on beyond method=refined's (covis, coverage). An unknown name, or with under method=paper, is a 400."}
        - {name: without, in: query, schema: {type: string}, description: "Comma-separated refinements to switch off under method=refined (composite, covis, merge, features, coverage, whole). An unknown name, or without under method=paper, is a 400."}
      requestBody:
        required: true
        content:
          application/x-tar: {schema: {type: string, format: binary}}
          application/gzip: {schema: {type: string, format: binary}}
          application/zip: {schema: {type: string, format: binary}}
          application/octet-stream: {schema: {type: string, format: binary}}
          multipart/form-data:
            schema:
              type: object
              description: One file part (any field name) holding the archive; text parts are ignored (parameters go in the query string).
              properties:
                scene: {type: string, format: binary}
      responses:
        "202":
          description: Staged and queued.
          headers:
            Location: {schema: {type: string}}
          content:
            application/json:
              schema:
                type: object
                properties:
                  id: {type: string}
                  name: {type: string}
                  status: {type: string, const: queued}
                  links: {$ref: "#/components/schemas/Links"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {description: "An upload of photos without language features on a server that cannot preprocess (preprocess_unavailable).", content: {application/json: {schema: {$ref: "#/components/schemas/Error"}}}}
        "429":
          description: "The job queue is full (queue_full), or the uploads in flight hold the whole staging budget (staging_full, --max-staging)."
          headers:
            Retry-After: {schema: {type: integer}}
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Scene status (queued, running with progress, ready with counts, failed, canceled)
      responses:
        "200":
          description: The scene.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Scene"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
    delete:
      summary: Delete a scene (a running job is canceled at its next view)
      description: |
        204 means the scene is gone, whoever removed it: DELETEs of one scene that run at the
        same time (on one replica or several) may each answer 204. A DELETE of a scene that was
        already gone when it arrived answers 404.
      responses:
        "204": {description: Deleted.}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/cancel:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    post:
      summary: Cancel a scene's job (the scene stays, with status canceled)
      description: |
        A queued job is canceled at once; a running one stops at its next view, and its record
        then reads `canceled`. The answer is the record at the time of the request (a running
        job may still show `running`). Canceling a job that is over (ready, failed, canceled)
        is a 409.
      responses:
        "200":
          description: The scene.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Scene"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/select:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Select Gaussians by a text query
      parameters:
        - {name: q, in: query, required: true, schema: {type: string}, description: Query text.}
        - {$ref: "#/components/parameters/Mode"}
        - {$ref: "#/components/parameters/Delta"}
        - {$ref: "#/components/parameters/Negatives"}
        - {$ref: "#/components/parameters/Format"}
        - {name: indices, in: query, schema: {type: boolean, default: true}, description: "json: false leaves out the indices (null), for a client with the cluster ids."}
        - {name: camera, in: query, schema: {type: string}, description: Training camera name (format=png).}
        - {name: overlay, in: query, schema: {type: boolean}, description: "png: the RGB render with the selection tinted red instead of the alpha mask."}
        - {$ref: "#/components/parameters/Model"}
        - {$ref: "#/components/parameters/Strict"}
        - {$ref: "#/components/parameters/AlwaysSelect"}
      responses:
        "200": {$ref: "#/components/responses/Selection"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      summary: Select Gaussians by text or embedding
      description: The parameters are in the JSON body; a query string is refused (400), never ignored.
      requestBody: {$ref: "#/components/requestBodies/Select"}
      responses:
        "200": {$ref: "#/components/responses/Selection"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/segment:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    post:
      summary: 3D semantic segmentation into a list of classes
      description: Each cluster takes its most similar class; each Gaussian its cluster's class. The parameters are in the JSON body; a query string is refused (400).
      requestBody: {$ref: "#/components/requestBodies/Segment"}
      responses:
        "200": {$ref: "#/components/responses/Segment"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/field:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Download the distilled field.safetensors
      responses:
        "200":
          description: safetensors file (cluster_ids u16, cluster_features f32, cluster_sizes, mask provenance).
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/ply:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Download the scene's 3DGS PLY (as uploaded)
      description: Supports HTTP range requests (Range, 206) and Last-Modified / If-Modified-Since.
      responses:
        "200": {$ref: "#/components/responses/Ply"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/splat:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Download the scene as a compact .splat (32 bytes per Gaussian)
      description: |
        A compact `.splat` of the scene (the antimatter15 layout web viewers read): per Gaussian,
        in PLY order, position and scale (6 × f32 LE), RGBA (4 × u8: `0.5 + C0·f_dc`,
        `sigmoid(opacity)`), unit rotation (w, x, y, z) as 4 × u8 `q·128 + 128`: 32 bytes
        instead of the PLY's 248 for SH degree 3, without the view-dependent colour. Written
        on the first request (a whole-scene job: 429 `busy` applies), then served with ranges.
      responses:
        "200": {$ref: "#/components/responses/Splat"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/cameras:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: The scene's training cameras
      description: |
        OpenCV/COLMAP pinhole cameras: x right, y down, z forward; `u = fx·x/z + cx − 0.5` in
        pixel index coordinates. `rotation` (row-major) and `translation` map world to camera
        (`X_cam = R·X + t`); `position` is the camera centre in world coordinates.
      responses:
        "200":
          description: The cameras, in the scene's order.
          content:
            application/json:
              schema:
                type: object
                properties:
                  cameras:
                    type: array
                    items:
                      type: object
                      properties:
                        name: {type: string}
                        width: {type: integer}
                        height: {type: integer}
                        fx: {type: number}
                        fy: {type: number}
                        cx: {type: number}
                        cy: {type: number}
                        rotation: {type: array, items: {type: array, items: {type: number}}}
                        translation: {type: array, items: {type: number}}
                        position: {type: array, items: {type: number}}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/cluster-ids:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Every Gaussian's cluster id (little-endian u16, 65535 = unassigned), in PLY order
      description: What a viewer needs to highlight the clusters a query scores and to pick the cluster under the cursor.
      responses:
        "200": {$ref: "#/components/responses/ClusterIds"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/render:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: The RGB render from a training camera, as PNG (CPU; seconds on a large scene)
      parameters:
        - {$ref: "#/components/parameters/Camera"}
      responses:
        "200": {$ref: "#/components/responses/Png"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/export:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: Export, with the parameters in the query string
      description: "The POST's export; lists are comma-separated. Class names with commas, embeddings and indices: POST."
      parameters:
        - {$ref: "#/components/parameters/ExportAs"}
        - {name: classes, in: query, schema: {type: string}, description: "Class names, comma-separated (labels, colors).", example: "chair,table,sofa"}
        - {name: q, in: query, schema: {type: string}, description: "as=selection: select by this text."}
        - {name: clusters, in: query, schema: {type: string}, description: "as=selection: these cluster ids, comma-separated.", example: "3,7"}
        - {$ref: "#/components/parameters/Mode"}
        - {$ref: "#/components/parameters/Delta"}
        - {name: dilate, in: query, schema: {type: number}, description: "as=selection: add every Gaussian within this radius of a selected one."}
        - {$ref: "#/components/parameters/Model"}
        - {$ref: "#/components/parameters/Strict"}
        - {$ref: "#/components/parameters/AlwaysSelect"}
      responses:
        "200": {$ref: "#/components/responses/Ply"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      summary: Export the scene as a PLY with its labels, in segmentation colours, or the selection alone
      description: The parameters are in the JSON body; a query string is refused (400).
      requestBody: {$ref: "#/components/requestBodies/Export"}
      responses:
        "200": {$ref: "#/components/responses/Ply"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
    get:
      summary: The scene's kept edits
      responses:
        "200":
          description: The edits, oldest id first.
          content:
            application/json:
              schema:
                type: object
                properties:
                  edits: {type: array, items: {$ref: "#/components/schemas/Edit"}}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      summary: Edit the Gaussians a selection picks (remove, extract, recolor, tint, opacity, translate, rotate, scale)
      description: |
        The operations apply in order to the selected Gaussians; every other record is copied
        byte for byte. A rotation also rotates the Gaussians' orientations and their
        spherical harmonics (degrees 1-3), so the object looks the same from the rotated
        view. `store: false` (default) answers the edited PLY; `store: true` keeps it as an
        edit of the scene (201): a derived scene with its own PLY and field that renders with
        the scene's cameras and answers select, segment and export. The parameters are in the
        JSON body; a query string is refused (400).
      requestBody: {$ref: "#/components/requestBodies/Edit"}
      responses:
        "200":
          description: The edited PLY (store false).
          headers:
            X-LightSplat-Selected: {schema: {type: integer}, description: Gaussians the selection picked.}
            X-LightSplat-Gaussians: {schema: {type: integer}, description: Gaussians in the edited PLY.}
            X-LightSplat-Edited: {schema: {type: integer}, description: Gaussians whose values changed.}
            X-LightSplat-Warning: {schema: {type: string}, description: Why a text selection may be noise.}
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        "201":
          description: The kept edit (store true); Location names it.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Edit"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: A kept edit
      responses:
        "200":
          description: The edit.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Edit"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
    delete:
      summary: Delete a kept edit
      responses:
        "204": {description: Deleted.}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/select:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: Select Gaussians of an edit by a text query (as /scenes/{id}/select)
      parameters:
        - {name: q, in: query, required: true, schema: {type: string}, description: Query text.}
        - {$ref: "#/components/parameters/Mode"}
        - {$ref: "#/components/parameters/Delta"}
        - {$ref: "#/components/parameters/Negatives"}
        - {$ref: "#/components/parameters/Format"}
        - {name: indices, in: query, schema: {type: boolean, default: true}, description: "json: false leaves out the indices (null), for a client with the cluster ids."}
        - {name: camera, in: query, schema: {type: string}, description: Training camera name (format=png).}
        - {name: overlay, in: query, schema: {type: boolean}, description: "png: the RGB render with the selection tinted red instead of the alpha mask."}
        - {$ref: "#/components/parameters/Model"}
        - {$ref: "#/components/parameters/Strict"}
        - {$ref: "#/components/parameters/AlwaysSelect"}
      responses:
        "200": {$ref: "#/components/responses/Selection"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      summary: Select Gaussians of an edit by text or embedding (as /scenes/{id}/select)
      requestBody: {$ref: "#/components/requestBodies/Select"}
      responses:
        "200": {$ref: "#/components/responses/Selection"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/segment:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    post:
      summary: Segment an edit into classes (as /scenes/{id}/segment)
      requestBody: {$ref: "#/components/requestBodies/Segment"}
      responses:
        "200": {$ref: "#/components/responses/Segment"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/ply:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: Download an edit's PLY
      responses:
        "200": {$ref: "#/components/responses/Ply"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/splat:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: Download an edit as a compact .splat
      responses:
        "200": {$ref: "#/components/responses/Splat"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/cluster-ids:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: An edit's cluster ids (as /scenes/{id}/cluster-ids)
      responses:
        "200": {$ref: "#/components/responses/ClusterIds"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/render:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: An edit's RGB render from a training camera of its scene, as PNG
      parameters:
        - {$ref: "#/components/parameters/Camera"}
      responses:
        "200": {$ref: "#/components/responses/Png"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /scenes/{id}/edits/{eid}/export:
    parameters:
      - {$ref: "#/components/parameters/SceneId"}
      - {$ref: "#/components/parameters/EditId"}
    get:
      summary: Export an edit, with the parameters in the query string (as GET /scenes/{id}/export)
      parameters:
        - {$ref: "#/components/parameters/ExportAs"}
        - {name: classes, in: query, schema: {type: string}}
        - {name: q, in: query, schema: {type: string}}
        - {name: clusters, in: query, schema: {type: string}}
        - {$ref: "#/components/parameters/Mode"}
        - {$ref: "#/components/parameters/Delta"}
        - {name: dilate, in: query, schema: {type: number}}
        - {$ref: "#/components/parameters/Model"}
        - {$ref: "#/components/parameters/Strict"}
        - {$ref: "#/components/parameters/AlwaysSelect"}
      responses:
        "200": {$ref: "#/components/responses/Ply"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      summary: Export an edit (as /scenes/{id}/export)
      requestBody: {$ref: "#/components/requestBodies/Export"}
      responses:
        "200": {$ref: "#/components/responses/Ply"}
        "400": {$ref: "#/components/responses/Error"}
        "414": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  parameters:
    SceneId:
      name: id
      in: path
      required: true
      schema: {type: string}
    EditId:
      name: eid
      in: path
      required: true
      schema: {type: string}
    ExportAs:
      name: as
      in: query
      required: true
      schema: {type: string, enum: [labels, colors, colours, selection]}
      description: "labels: cluster_id and label properties; colors (colours accepted): a palette colour per class or cluster; selection: the selected Gaussians alone."
    Camera:
      name: camera
      in: query
      required: true
      schema: {type: string}
      description: A training camera of the scene (by name).
    Mode:
      name: mode
      in: query
      schema: {type: string, enum: [top1, multi], default: top1}
      description: "top1: the best cluster; multi: every cluster within delta of the best."
    Delta:
      name: delta
      in: query
      schema: {type: number, default: 0.05}
      description: Cosine margin of mode=multi (relevancy margin with negatives).
    Negatives:
      name: negatives
      in: query
      schema: {type: string, maxLength: 4200}
      description: |
        Rank clusters by LERF's relevancy against these phrases instead of the cosine:
        `canonical` ("object,things,stuff,texture") or up to 16 comma-separated phrases of at
        most 256 bytes each, encoded with the query's encoder. A cluster one of them explains as
        well as the query loses; each cluster's score is then its relevancy (0 to 1).
    Format:
      name: format
      in: query
      schema: {type: string, enum: [json, indices, u32, bitmask, png, ply], default: json}
      description: |
        The formats of `lightsplat select --format` too. json: clusters, count and indices;
        indices: whitespace-separated text; u32: little-endian Gaussian indices; bitmask: one
        bit per Gaussian (bit i%8 of byte i/8); png: the selection's alpha from `camera`;
        ply: the selected Gaussians alone, every property kept (`lightsplat export --as
        selection`).
    Model:
      name: model
      in: query
      schema: {type: string}
      description: "The text encoder by name (see /readyz); default: the one the scene's features record, else the first."
    Strict:
      name: strict
      in: query
      schema: {type: boolean, default: false}
      description: "Refuse with 422 encoder_mismatch instead of answering with a warning."
    AlwaysSelect:
      name: always_select
      in: query
      schema: {type: boolean, default: false}
      description: "Select the best clusters even when the query matches nothing in the scene (by default such a query's selection is empty, with match: false)."
  requestBodies:
    Select:
      required: true
      content:
        application/json:
          schema:
            type: object
            properties:
              text: {type: string}
              embedding: {type: array, items: {type: number}, description: "Length D (the scene's feature dimension)."}
              mode: {type: string, enum: [top1, multi]}
              delta: {type: number}
              negatives:
                description: "As the negatives query parameter: `canonical`, comma-separated phrases, or a list of up to 16 phrases."
                oneOf:
                  - {type: string}
                  - {type: array, maxItems: 16, items: {type: string, minLength: 1, maxLength: 256}}
              format: {type: string, enum: [json, indices, u32, bitmask, png, ply]}
              indices: {type: boolean, default: true, description: "json: false leaves out the indices."}
              camera: {type: string}
              overlay: {type: boolean}
              model: {type: string, description: "The text encoder by name (see /readyz); default: the one the scene's features record, else the first."}
              strict: {type: boolean, description: "Refuse (422 encoder_mismatch) instead of warning."}
              always_select: {type: boolean, default: false, description: "Select the best clusters even when the query matches nothing in the scene."}
          examples:
            text:
              summary: Every cluster within 0.05 of the best for "sofa"
              value: {text: sofa, mode: multi, delta: 0.05}
            bitmask:
              summary: The best cluster for "cup" as one bit per Gaussian
              value: {text: cup, format: bitmask}
    Segment:
      required: true
      content:
        application/json:
          schema:
            type: object
            properties:
              classes: {type: array, items: {type: string}, description: Class names (encoded as text).}
              embeddings: {type: array, items: {type: array, items: {type: number}}}
              format: {type: string, enum: [json, u16], description: "json: counts per class; u16: one little-endian label per Gaussian, 65535 = none (the label type of `lightsplat segment` too)."}
              model: {type: string, description: "The text encoder by name (classes)."}
              strict: {type: boolean, description: "Refuse (422 encoder_mismatch) instead of warning."}
              label_all: {type: boolean, default: false, description: "Label every clustered Gaussian with its most similar class. By default a cluster keeps its class only when it stands out for that class as a matching query's best cluster does (the no-match test), else it is none (65535)."}
          examples:
            classes:
              summary: Counts per class
              value: {classes: [chair, table, sofa, floor]}
            labels:
              summary: One u16 label per Gaussian
              value: {classes: [cup, bowl], format: u16}
    Edit:
      required: true
      content:
        application/json:
          schema:
            type: object
            required: [selection, ops]
            properties:
              selection: {$ref: "#/components/schemas/EditSelection"}
              ops: {type: array, maxItems: 64, minItems: 1, items: {$ref: "#/components/schemas/Op"}}
              store: {type: boolean, default: false, description: "Keep the result as an edit of the scene instead of answering the PLY."}
              model: {type: string, description: The text encoder by name (a text selection).}
              strict: {type: boolean, description: "Refuse (422 encoder_mismatch) instead of warning."}
              always_select: {type: boolean, default: false, description: "A text leaf that names nothing in the scene (no match) selects its best clusters instead of nothing."}
          examples:
            recolor:
              summary: Paint every cup yellow, answer the PLY
              value: {selection: {text: cup, mode: multi}, ops: [{op: recolor, color: "#ffd000"}]}
            remove:
              summary: Remove the cups with the Gaussians within 1 cm of them
              value: {selection: {text: cup, mode: multi, dilate: 0.01}, ops: [{op: remove}]}
            combined:
              summary: Recolour the chairs in a box, less the cushions, trimmed by 1 cm
              value:
                selection:
                  shrink:
                    radius: 0.01
                    of:
                      difference:
                        - intersection:
                            - {text: chair, mode: multi}
                            - {box: {min: [-1, -1, 0], max: [1, 1, 2]}}
                        - {text: cushion, mode: multi}
                ops: [{op: recolor, color: "#ffd000"}]
            move:
              summary: Lift cluster 12 by 10 cm, turn it 90° about z and enlarge it 1.5x; keep the edit
              value:
                selection: {clusters: [12]}
                ops:
                  - {op: translate, offset: [0, 0, 0.1]}
                  - {op: rotate, axis: [0, 0, 1], degrees: 90}
                  - {op: enlarge, factor: 1.5}
                store: true
    Export:
      required: true
      content:
        application/json:
          schema:
            type: object
            required: [as]
            properties:
              as:
                type: string
                enum: [labels, colors, colours, selection]
                description: |
                  labels: every Gaussian with two more ushort properties, cluster_id and label
                  (the class index, 65535 = none; all 65535 without classes); colors (the name;
                  colours is accepted too): the SH
                  DC term set to a palette colour per class (with classes) or per cluster, the
                  higher bands zeroed, for any 3DGS viewer; selection: the selected Gaussians
                  alone.
              classes: {type: array, items: {type: string}, description: Class names (labels, colors).}
              embeddings: {type: array, items: {type: array, items: {type: number}}, description: Class embeddings (labels, colors).}
              selection: {$ref: "#/components/schemas/EditSelection"}
              model: {type: string}
              strict: {type: boolean}
              always_select: {type: boolean, default: false, description: "A text leaf that names nothing in the scene (no match) selects its best clusters instead of nothing."}
          examples:
            labels:
              summary: Every Gaussian with its cluster and class (cluster_id, label)
              value: {as: labels, classes: [chair, table, sofa, floor]}
            colors:
              summary: One colour per cluster, for any splat viewer
              value: {as: colors}
            selection:
              summary: The sofa alone
              value: {as: selection, selection: {text: sofa, mode: multi}}
  responses:
    Error:
      description: An error.
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    Selection:
      description: |
        The selection. Binary, text and PNG formats carry X-Lightsplat-Count,
        X-Lightsplat-Gaussians and X-Lightsplat-Match. A query matches when its best
        cluster stands out above the median cluster at least 1.85 times as far as LERF's
        canonical negatives do in the same scene (`match_score`; a field of fewer than 8
        clusters is not judged and always matches); one that matches nothing answers an empty
        selection with `match: false` (unless always_select). A text
        query's answer names its encoder (X-LightSplat-Encoder, and `encoder` in JSON) and,
        when the scene records another encoder or the best cluster scores implausibly for the
        features' own space (best cosine < 0.15 and < 0.12 above the median cluster), says so
        in X-LightSplat-Warning and `warning`. A text through the bundled test encoder
        (random weights) on a scene whose features do not record it is refused with 422
        encoder_mismatch unless the server runs with --allow-test-encoder.
      headers:
        X-LightSplat-Encoder: {schema: {type: string}, description: The encoder of a text query.}
        X-LightSplat-Warning: {schema: {type: string}, description: Why the answer may be noise.}
        X-LightSplat-Match: {schema: {type: string, enum: ["true", "false"]}, description: "false: the query names nothing in the scene."}
      content:
        application/json:
          schema:
            type: object
            properties:
              scene: {type: string}
              mode: {type: object}
              negatives: {type: [array, "null"], items: {type: string}, description: "The phrases clusters were ranked against (null: by cosine)."}
              clusters:
                type: array
                items:
                  type: object
                  properties:
                    id: {type: integer}
                    score: {type: number}
                    gaussians: {type: integer}
              count: {type: integer}
              gaussians: {type: integer}
              indices: {type: [array, "null"], items: {type: integer}, description: "null with indices=false."}
              encoder: {$ref: "#/components/schemas/Encoder"}
              warning: {type: [string, "null"]}
              match: {type: boolean, description: "false: the query names nothing in the scene (the selection is then empty unless always_select)."}
              best_score: {type: [number, "null"], description: "The best cluster's cosine (null when no cluster owns a Gaussian)."}
              match_score: {type: [number, "null"], description: "How far the best cluster stands out above the median cluster, as a multiple of how far LERF's canonical negatives stand out in the same scene (null: not judged: an embedding on a server without a text encoder, or a field of fewer than 8 clusters)."}
        text/plain:
          schema: {type: string, description: "format=indices"}
        application/octet-stream:
          schema: {type: string, format: binary}
        image/png:
          schema: {type: string, format: binary}
    Segment:
      description: Labels.
      content:
        application/json:
          schema:
            type: object
            properties:
              scene: {type: string}
              gaussians: {type: integer}
              unlabeled: {type: integer}
              encoder: {$ref: "#/components/schemas/Encoder"}
              warning: {type: [string, "null"], description: "Why the answer may be noise (see select)."}
              classes:
                type: array
                items:
                  type: object
                  properties:
                    index: {type: integer}
                    name: {type: [string, "null"]}
                    gaussians: {type: integer}
        application/octet-stream:
          schema: {type: string, format: binary}
    Ply:
      description: A binary little-endian 3DGS PLY (an attachment), streamed.
      headers:
        X-LightSplat-Gaussians: {schema: {type: integer}, description: Gaussians in the file (exports).}
      content:
        application/octet-stream:
          schema: {type: string, format: binary}
    Splat:
      description: 32 bytes per Gaussian (see GET /scenes/{id}/splat), an attachment; HTTP ranges.
      content:
        application/octet-stream:
          schema: {type: string, format: binary}
    ClusterIds:
      description: One little-endian u16 per Gaussian.
      headers:
        X-LightSplat-Gaussians: {schema: {type: integer}}
        X-LightSplat-Clusters: {schema: {type: integer}}
      content:
        application/octet-stream:
          schema: {type: string, format: binary}
    Png:
      description: A PNG image.
      content:
        image/png:
          schema: {type: string, format: binary}
  schemas:
    EditSelection:
      type: object
      description: |
        A selection expression: an object with exactly one of text, embedding, clusters,
        indices, box, sphere (leaves) or union, intersection, difference, grow, shrink
        (combinations of selections). mode and delta apply to text and embedding (as select;
        a leaf without mode is top1); dilate on a leaf adds every Gaussian within that radius
        (world units) of a selected one (the same as grow), for the Gaussians a cluster misses
        at an object's edge. box: the Gaussians whose centre is in [min, max] (bounds
        included); sphere: within radius of centre (center is read too). union: selected by
        any; intersection: by all; difference [a, b]: by a and not b; grow: plus every
        Gaussian within radius of a selected one; shrink: less every selected Gaussian with an
        unselected one within radius. At most 16 levels and 64 nodes, and every grow, shrink
        and dilate of one selection share one bound on their work (a 422 past it). A
        malformed selection (two kinds in one object, an unknown or repeated key, past the
        levels or nodes) is a 400; a meaningless number (a radius ≤ 0, min > max) a 422
        invalid_edit.
      additionalProperties: false
      properties:
        text: {type: string}
        embedding: {type: array, items: {type: number}}
        clusters: {type: array, items: {type: integer}}
        indices: {type: array, items: {type: integer}}
        box: {$ref: "#/components/schemas/SelectionBox"}
        sphere: {$ref: "#/components/schemas/SelectionSphere"}
        mode: {type: string, enum: [top1, multi]}
        delta: {type: number}
        dilate: {type: number, exclusiveMinimum: 0}
        union: {type: array, minItems: 1, maxItems: 63, items: {$ref: "#/components/schemas/EditSelection"}}
        intersection: {type: array, minItems: 1, maxItems: 63, items: {$ref: "#/components/schemas/EditSelection"}}
        difference: {type: array, minItems: 2, maxItems: 2, items: {$ref: "#/components/schemas/EditSelection"}}
        grow: {$ref: "#/components/schemas/SelectionRadius"}
        shrink: {$ref: "#/components/schemas/SelectionRadius"}
    SelectionBox:
      type: object
      required: [min, max]
      additionalProperties: false
      properties:
        min: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
        max: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
    SelectionSphere:
      type: object
      required: [radius]
      additionalProperties: false
      description: The centre as centre (or center).
      properties:
        centre: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
        center: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
        radius: {type: number, exclusiveMinimum: 0}
    SelectionRadius:
      type: object
      required: [radius, of]
      additionalProperties: false
      properties:
        radius: {type: number, exclusiveMinimum: 0}
        of: {$ref: "#/components/schemas/EditSelection"}
    StoredSelection:
      type: object
      description: |
        What a kept edit selected: its selection expression (EditSelection) with each query
        leaf's mode filled in (and delta for multi), cluster lists sorted and each once, and
        every index list as indices_count, how many distinct Gaussians it named (the set the
        edit selected is its `selection.bitmask` file on disk). A grow of a leaf is written as
        the leaf's dilate, so a flat selection reads as it did before expressions.
      additionalProperties: false
      properties:
        text: {type: string}
        embedding: {type: array, items: {type: number}}
        clusters: {type: array, items: {type: integer}}
        indices_count: {type: integer, minimum: 0}
        box: {$ref: "#/components/schemas/SelectionBox"}
        sphere: {$ref: "#/components/schemas/SelectionSphere"}
        mode: {type: string, enum: [top1, multi]}
        delta: {type: number}
        dilate: {type: number}
        union: {type: array, items: {$ref: "#/components/schemas/StoredSelection"}}
        intersection: {type: array, items: {$ref: "#/components/schemas/StoredSelection"}}
        difference: {type: array, minItems: 2, maxItems: 2, items: {$ref: "#/components/schemas/StoredSelection"}}
        grow: {$ref: "#/components/schemas/StoredRadius"}
        shrink: {$ref: "#/components/schemas/StoredRadius"}
    StoredRadius:
      type: object
      required: [radius, of]
      additionalProperties: false
      properties:
        radius: {type: number}
        of: {$ref: "#/components/schemas/StoredSelection"}
    Op:
      type: object
      required: [op]
      description: |
        remove: drop the selection; extract: keep only it; opacity {factor ≥ 0}; recolor
        {color "#rrggbb", bands (the higher SH bands' factor, default 0)}; tint {color,
        amount in [0, 1]}; translate {offset [x, y, z]}; rotate {quaternion [w, x, y, z]
        or axis [x, y, z] and degrees} about the selection's centroid; scale (alias
        enlarge) {factor > 0} about the centroid. The British recolour (for recolor) and
        colour (for color) are accepted too. A bad value is a 422 invalid_edit; an unknown op
        or field a 400.
      properties:
        op: {type: string, enum: [remove, extract, opacity, recolor, recolour, tint, translate, rotate, scale, enlarge]}
        factor: {type: number}
        color: {type: string, pattern: "^#?[0-9a-fA-F]{6}$"}
        colour: {type: string, pattern: "^#?[0-9a-fA-F]{6}$", description: The same as color.}
        bands: {type: number}
        amount: {type: number}
        offset: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
        quaternion: {type: array, items: {type: number}, minItems: 4, maxItems: 4}
        axis: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
        degrees: {type: number}
    Edit:
      type: object
      properties:
        id: {type: string}
        scene: {type: string}
        created: {type: integer, description: Unix seconds.}
        ops: {type: array, items: {$ref: "#/components/schemas/Op"}}
        selection: {$ref: "#/components/schemas/StoredSelection"}
        selected: {type: integer, description: Gaussians the selection picked.}
        gaussians: {type: integer, description: Gaussians in the edit.}
        edited: {type: integer, description: Gaussians whose values changed.}
        bytes: {type: integer, description: Size of the edit's PLY.}
        warning: {type: [string, "null"], description: "On creation: why a text selection may be noise."}
        links: {type: object}
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code:
              type: string
              enum: [bad_request, bad_archive, unauthorized, not_found, no_route, method_not_allowed, not_ready, conflict, empty_field, too_large, uri_too_long, headers_too_large, timeout, unsupported_media_type, dimension_mismatch, encoder_mismatch, invalid_edit, too_many_edits, preprocess_unavailable, queue_full, busy, staging_full, encoder_unavailable, shutting_down, store_unavailable, store_outcome_unknown, internal, http_error]
            message: {type: string}
    Encoder:
      type: [object, "null"]
      description: The text encoder that encoded the query (null for an embedding).
      properties:
        name: {type: string}
        dim: {type: integer}
    Links:
      type: object
      properties:
        self: {type: string}
        cancel: {type: string}
        select: {type: string}
        segment: {type: string}
        field: {type: string}
        cameras: {type: string}
        cluster_ids: {type: string}
        view: {type: string, description: The scene in the web viewer.}
        ply: {type: string}
        splat: {type: string}
        render: {type: string}
        export: {type: string}
        edits: {type: string}
    Scene:
      type: object
      required: [id, name, status]
      properties:
        id: {type: string}
        name: {type: string}
        status: {type: string, enum: [queued, running, ready, failed, canceled]}
        params: {type: object, description: "Distillation parameters as requested (contrib, noise, iou, feat, level, ablation, thresholds, refine: the refinements in force, all false for method=paper); with thresholds=auto the values used are in calibration."}
        created: {type: integer, description: "Unix seconds: when the upload was acknowledged (the job enqueued)."}
        updated: {type: integer, description: Unix seconds of the record's last change.}
        started: {type: integer, description: Unix seconds when a worker last started the job (absent before).}
        finished: {type: integer, description: "Unix seconds when the job became ready, failed or canceled (absent before)."}
        attempts: {type: integer, description: Times a worker started the job.}
        stage: {type: string, enum: [loading, preprocess, calibrate, inject, cluster, saving], description: "running: what the job is doing (preprocess: SAM and CLIP over the photos, for an upload without language features)."}
        views_done: {type: integer, description: "running: views injected; in the preprocess stage, photos preprocessed."}
        views_total: {type: integer}
        preprocess: {type: string, enum: [always, never], description: "The upload's preprocess= when not auto."}
        counts: {type: object, description: "ready: masks, clusters, Gaussians assigned."}
        timings: {type: object, description: "ready: seconds per stage."}
        resident_bytes: {type: integer, description: "ready: bytes held in memory for this scene."}
        warnings:
          type: array
          items: {type: string}
          description: "ready: what the counts say about the thresholds (e.g. most masks below τ_noise, with a value to try); absent when healthy. A distillation with no clusters is a failed job (invalid_parameters), never ready."
        calibration:
          type: object
          description: "ready, uploaded with thresholds=auto: the derived contrib and noise beside the preset's (preset_contrib, preset_noise), and what the probe measured: views, pixels, weight_share_at_preset, weight_share, members_per_view, reference_weight_share, reference_members_per_view, seconds. See docs/thresholds.md."
          properties:
            contrib: {type: number}
            noise: {type: integer}
            preset_contrib: {type: number}
            preset_noise: {type: integer}
            views: {type: array, items: {type: string}}
        error:
          type: object
          description: "failed: what went wrong."
          required: [code, message]
          properties:
            code:
              type: string
              enum: [invalid_scene, invalid_parameters, too_large, render_failed, storage, preprocess_failed, internal]
            message: {type: string}
        links: {$ref: "#/components/schemas/Links"}
