openapi: 3.0.3
info:
  title: Vigil agent HTTP API
  version: "1"
  description: |
    The operator API of vigil-agent: status, mission control, clusters and their evidence
    images, run log listing and download. Served by the agent on `api.bind` (default
    127.0.0.1:7476). When `api.token_file` is set every request needs
    `Authorization: Bearer <token>` (401 otherwise); without a token the agent only binds a
    loopback address. Errors are JSON `{"error": kind, "message": text}`.
    Requests without the token are answered 401 and their connection is closed. A request's
    headers must be complete within `api.header_read_timeout_s` and at most 64 KiB (431
    beyond); connections still sending headers are bounded in total and per address (the
    oldest is closed at a bound). Site and run names are 1..=128 characters of
    `[A-Za-z0-9_.-]`, not starting with `.`; query texts hold no control characters. Bodies
    breaking either are refused with 400 and change nothing. Bodies over `api.max_body_bytes`
    are refused with 413; a request not done within `api.request_timeout_s` (its body read,
    its answer begun) is answered 503 `timeout`.
    A test (`openapi_matches_the_router` in agent/src/api/routes/tests.rs) checks that the paths and methods below are
    exactly the agent's router table, and that the router serves exactly those.
servers:
  - url: http://127.0.0.1:7476
security:
  - bearer: []
paths:
  /v1/status:
    get:
      summary: Every counter, each bound's fill, VLM queue/latency/reachability, disk use, current run.
      responses:
        "200":
          description: Status.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Status" }
        "401": { $ref: "#/components/responses/Error" }
        "503": { $ref: "#/components/responses/Error" }
  /v1/runs:
    post:
      summary: Start a baseline or patrol run (optionally setting the queries first).
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/StartRun" }
      responses:
        "201":
          description: Started.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/CommandResult" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "503": { $ref: "#/components/responses/Error" }
        "507":
          description: Not started, nothing changed; the run archive's disk is full or out of budget.
          content:
            application/json:
              schema:
                type: object
                properties:
                  error: { type: string, enum: [insufficient_storage] }
                  message: { type: string }
  /v1/runs/current/stop:
    post:
      summary: Stop the active run.
      responses:
        "200":
          description: Stopped.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/CommandResult" }
        "401": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
  /v1/queries:
    put:
      summary: Replace the active text queries.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              required: [queries]
              properties:
                queries: { type: array, items: { $ref: "#/components/schemas/QueryText" } }
      responses:
        "200":
          description: Set.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/CommandResult" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
  /v1/clusters:
    get:
      summary: Object hypotheses of the current or last run, largest first.
      parameters:
        - { name: verdict, in: query, schema: { type: string, enum: [candidate, changed, unchanged, unverified] } }
        - { name: query, in: query, schema: { type: string }, description: Exact query text. }
        - { name: run, in: query, schema: { type: string }, description: Run name or id; 404 unless it is the run the agent holds. }
      responses:
        "200":
          description: Clusters.
          content:
            application/json:
              schema:
                type: object
                properties:
                  run: { $ref: "#/components/schemas/Run" }
                  total: { type: integer }
                  clusters: { type: array, items: { $ref: "#/components/schemas/Cluster" } }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/clusters/{id}:
    get:
      summary: One cluster with its evidence images.
      parameters:
        - { $ref: "#/components/parameters/ClusterId" }
      responses:
        "200":
          description: The cluster.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Cluster" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/clusters/{id}/evidence:
    get:
      summary: The cluster's evidence images (baseline left, current right).
      parameters:
        - { $ref: "#/components/parameters/ClusterId" }
      responses:
        "200":
          description: Images.
          content:
            application/json:
              schema: { type: array, items: { $ref: "#/components/schemas/Evidence" } }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/clusters/{id}/evidence/{name}:
    get:
      summary: One evidence image (JPEG).
      parameters:
        - { $ref: "#/components/parameters/ClusterId" }
        - { name: name, in: path, required: true, schema: { type: string } }
      responses:
        "200":
          description: The image.
          content:
            image/jpeg: {}
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/logs:
    get:
      summary: Run logs (MCAP) in the record folder.
      responses:
        "200":
          description: Logs by name. `writing` logs are refused on download until finished.
          content:
            application/json:
              schema:
                type: object
                properties:
                  logs: { type: array, items: { $ref: "#/components/schemas/Log" } }
        "401": { $ref: "#/components/responses/Error" }
  /v1/logs/{name}:
    get:
      summary: Download a run log; HTTP Range (one range) for resuming.
      parameters:
        - { $ref: "#/components/parameters/LogName" }
        - { name: Range, in: header, schema: { type: string, example: "bytes=1048576-" } }
      responses:
        "200": { $ref: "#/components/responses/LogBytes" }
        "206": { $ref: "#/components/responses/LogBytes" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "416": { $ref: "#/components/responses/Error" }
    head:
      summary: Size and SHA-256 of a run log without its bytes.
      parameters:
        - { $ref: "#/components/parameters/LogName" }
      responses:
        "200": { $ref: "#/components/responses/LogBytes" }
        "404": { description: No such log. }
        "409": { description: Still being written. }
components:
  securitySchemes:
    bearer: { type: http, scheme: bearer }
  parameters:
    ClusterId:
      name: id
      in: path
      required: true
      description: "`<query slug>-<cluster id>`, e.g. `small-items-12`."
      schema: { type: string }
    LogName:
      name: name
      in: path
      required: true
      description: A name from GET /v1/logs (looked up in the listing; never a path).
      schema: { type: string }
  responses:
    Error:
      description: An error.
      content:
        application/json:
          schema:
            type: object
            properties:
              error: { type: string }
              message: { type: string }
    LogBytes:
      description: The bytes (or the requested range).
      headers:
        Content-Length: { schema: { type: integer } }
        Content-Range: { schema: { type: string }, description: "206: bytes START-END/SIZE" }
        Accept-Ranges: { schema: { type: string, enum: [bytes] } }
        X-Vigil-SHA256: { schema: { type: string }, description: SHA-256 (hex) of the whole file. }
        ETag: { schema: { type: string } }
      content:
        application/octet-stream: {}
  schemas:
    StartRun:
      type: object
      required: [kind, site]
      additionalProperties: false
      properties:
        kind: { type: string, enum: [baseline, patrol] }
        site: { $ref: "#/components/schemas/Name" }
        queries: { type: array, items: { $ref: "#/components/schemas/QueryText" } }
        baseline:
          allOf: [{ $ref: "#/components/schemas/Name" }]
          nullable: true
          description: Baseline run (patrol; default the latest).
        unregistered: { type: boolean, default: false, description: "Patrol poses are not in the baseline's frame: relocalise and align the run first." }
    Name:
      type: string
      description: A site or run name (ipc_types::validate_name).
      pattern: "^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}$"
    QueryText:
      type: string
      description: An open-vocabulary query, at most 64 UTF-8 bytes, no control characters (Unicode Cc).
      pattern: "^[^\\u0000-\\u001F\\u007F-\\u009F]+$"
    CommandResult:
      type: object
      properties:
        message: { type: string }
        run: { $ref: "#/components/schemas/Run" }
    Run:
      type: object
      nullable: true
      properties:
        run_id: { type: integer }
        name: { type: string }
        site: { type: string }
        kind: { type: string, enum: [Baseline, Patrol] }
        baseline: { type: string, nullable: true }
        active: { type: boolean }
        keyframes: { type: integer }
    Counter:
      type: object
      properties:
        name: { type: string }
        count: { type: integer }
    Status:
      type: object
      properties:
        version: { type: string }
        service_prefix: { type: string }
        uptime_s: { type: number }
        frames_received: { type: integer }
        frames_accepted: { type: integer }
        frames_rejected: { type: array, items: { $ref: "#/components/schemas/Counter" } }
        frames_lost: { type: integer }
        streams_seen: { type: integer }
        keyframes: { type: integer }
        frame_rate_hz: { type: number }
        keyframe_rate_hz: { type: number }
        last_frame: { type: array, nullable: true, items: { type: integer } }
        query_version: { type: integer }
        queries: { type: array, items: { type: string } }
        run: { $ref: "#/components/schemas/Run" }
        warnings:
          type: array
          description: What the operator must know now, one sentence each (every detection of the run refused, a baseline only partly archived); empty when all is well.
          items: { type: string }
        registration:
          type: object
          nullable: true
          description: Alignment of an unregistered run into its baseline's frame (null for registered runs).
          properties:
            state: { type: string, enum: [loading, load_failed, unaligned, aligned, stale] }
            pairs: { type: integer }
            inliers: { type: integer }
            baseline_from_run_translation_m: { type: array, nullable: true, items: { type: number } }
            baseline_from_run_quat_xyzw: { type: array, nullable: true, items: { type: number } }
            rms_m: { type: number, nullable: true }
            rms_deg: { type: number, nullable: true }
            recent_m: { type: number, nullable: true }
            recent_deg: { type: number, nullable: true }
        bounds:
          type: array
          items:
            type: object
            properties:
              name: { type: string }
              len: { type: integer }
              capacity: { type: integer }
              fill: { type: number }
              dropped: { type: integer }
        counters: { type: array, items: { $ref: "#/components/schemas/Counter" } }
        fusion: { type: array, items: { type: object } }
        clusters_total: { type: integer }
        vlm:
          type: object
          properties:
            enabled: { type: boolean }
            reachable: { type: boolean, nullable: true }
            queue_depth: { type: integer }
            queue_capacity: { type: integer }
            in_flight: { type: integer }
            median_latency_ms: { type: integer, nullable: true }
            sent: { type: integer }
            answered: { type: integer }
            failed: { type: integer }
        disk:
          type: object
          properties:
            record_dir: { type: string }
            record_bytes: { type: integer }
            record_budget_bytes: { type: integer }
            record_fs_free_bytes: { type: integer, nullable: true }
            data_dir: { type: string }
            archive_bytes: { type: integer, nullable: true }
            archive_budget_bytes: { type: integer }
            data_fs_free_bytes: { type: integer, nullable: true }
        api:
          type: object
          properties:
            requests: { type: integer }
            unauthorized: { type: integer }
            bad_paths: { type: integer }
            too_large: { type: integer }
            busy: { type: integer }
            file_bytes_served: { type: integer }
            connections: { type: integer }
            reading_headers: { type: integer, description: Connections sending a request's headers now (idle keep-alive included). }
            shed: { type: integer, description: Connections closed unfinished at the bound on those sending headers. }
            header_timeouts: { type: integer, description: Connections closed for not completing a request's headers in time. }
            headers_too_large: { type: integer, description: Requests refused for headers over 64 KiB (431). }
            timeouts: { type: integer, description: Requests over api.request_timeout_s (503 timeout). }
    Cluster:
      type: object
      properties:
        id: { type: string }
        cluster_id: { type: integer }
        run_id: { type: integer }
        query: { type: string }
        verdict: { type: string, enum: [candidate, changed, unchanged, unverified] }
        decided_by: { type: string }
        likelihood: { type: number, nullable: true }
        local_likelihood: { type: number, nullable: true }
        prefilter: { type: string }
        prefilter_score: { type: number, nullable: true }
        vlm_votes: { type: array, items: { type: integer } }
        reason: { type: string, description: "Why the verdict is unverified (e.g. awaiting the VLM); empty otherwise" }
        voxels: { type: integer }
        points: { type: integer }
        mean_likelihood: { type: number }
        centroid_m: { type: array, items: { type: number } }
        min_m: { type: array, items: { type: number } }
        max_m: { type: array, items: { type: number } }
        keyframes: { type: integer }
        retired: { type: boolean }
        evidence: { type: array, items: { $ref: "#/components/schemas/Evidence" } }
    Evidence:
      type: object
      properties:
        name: { type: string }
        bytes: { type: integer }
        url: { type: string }
    Log:
      type: object
      properties:
        name: { type: string }
        bytes: { type: integer }
        modified_unix_s: { type: integer }
        writing: { type: boolean }
        finished: { type: boolean }
