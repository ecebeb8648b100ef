openapi: 3.1.0
info:
  title: GDN grasp service
  description: '6-DoF Franka Panda grasps from one partial point cloud (Grasp Diffusion
    Network). Poses are T_base_hand of pybullet_data''s panda.urdf `panda_hand` link.


    The request schema states every limit the service enforces that a JSON Schema
    can express: point counts, coordinate bounds, max_grasps, which fields exclude
    each other, camera_pose''s last row. Those limits are settings (GDN_MAX_POINTS,
    GDN_MAX_COORDINATE, …): a server''s own /openapi.json states its values, openapi.yaml
    the defaults, and GET /v1/model reports them (limits). The rest (finite, non-degenerate
    clouds, a rigid camera_pose rotation, top_k ≤ num_grasps, the model''s sampler
    steps, depth images, table geometry) the service checks: a 422 naming the field.'
  version: 1.0.0
paths:
  /v1/grasps:
    post:
      summary: Post Grasps
      description: Ranked grasps (T_base_hand) for one partial point cloud and the
        camera's pose.
      operationId: post_grasps_v1_grasps_post
      security:
      - {}
      - HTTPBearer: []
      parameters:
      - name: x-request-timeout
        in: header
        required: false
        schema:
          type: number
          maximum: 3600
          exclusiveMinimum: 0
        description: 'The client''s own timeout (s): the work stops when it passes,
          if it is shorter than the server''s GDN_REQUEST_TIMEOUT_S.'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/GraspRequest'
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/GraspResponse'
        '401':
          description: Missing or wrong API key (when configured).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '413':
          description: Body over the size limit.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '415':
          description: Body not sent as application/json.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '422':
          description: A field is invalid; details name it.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: Not ready, or busy (see Retry-After).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '408':
          description: The body took longer than the limit.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '504':
          description: 'The request''s deadline (the server''s, or X-Request-Timeout)
            passed: the work stopped.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /v1/model:
    get:
      summary: Get Model
      description: The served model's metadata and the service's limits.
      operationId: get_model_v1_model_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                additionalProperties: true
                type: object
                title: Response Get Model V1 Model Get
        '401':
          description: Missing or wrong API key (when configured).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
        '503':
          description: Not ready, or busy (see Retry-After).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
      security:
      - {}
      - HTTPBearer: []
  /healthz:
    get:
      summary: Healthz
      description: 'Liveness: the process answers.'
      operationId: healthz_healthz_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                additionalProperties:
                  type: string
                type: object
                title: Response Healthz Healthz Get
  /readyz:
    get:
      summary: Readyz
      description: 'Readiness: 200 once the model is loaded and a warm-up inference
        has run.'
      operationId: readyz_readyz_get
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema: {}
        '503':
          description: Service Unavailable
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
  /metrics:
    get:
      summary: Metrics Endpoint
      description: Prometheus metrics of this worker.
      operationId: metrics_endpoint_metrics_get
      responses:
        '200':
          description: Successful Response
          content:
            text/plain:
              schema:
                type: string
components:
  schemas:
    ApproachConstraint:
      properties:
        direction:
          items:
            type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Direction
          description: '[x, y, z] in the base frame (normalised by the service; not
            the zero vector): the approach (hand +z) the grasps should have, e.g.
            [0, 0, -1] for top-down grasps.'
        max_angle_deg:
          type: number
          maximum: 180.0
          exclusiveMinimum: 0.0
          title: Max Angle Deg
          description: Largest angle between a grasp's approach and direction.
      additionalProperties: false
      type: object
      required:
      - direction
      - max_angle_deg
      title: ApproachConstraint
    CleaningOptions:
      properties:
        table:
          type: boolean
          title: Table
          description: 'With a table that is known (table.height, table.plane, table.estimate)
            and the table filter on: drop the cloud''s points below it or at most
            table_band above it, the table''s (a mask grown onto it; counts.removed_table_points).
            A table taken from the cloud''s lowest point drops none: that point is
            the object''s.'
          default: true
        table_band:
          type: number
          maximum: 0.05
          minimum: 0.0
          title: Table Band
          description: Height above the table (m) under which a point is the table's.
          default: 0.003
        detached:
          type: boolean
          title: Detached
          description: 'Drop the cloud''s small detached parts (flying pixels, a segmenter''s
            false blobs): parts, cells of part_size touching, with less than min_part_fraction
            of its points; the largest part is always kept (counts.removed_detached_points).
            A clean view of one object is one part.'
          default: true
        part_size:
          type: number
          maximum: 0.05
          minimum: 0.002
          title: Part Size
          description: 'Cell size of the connected parts (m): points closer than it
            share a part.'
          default: 0.01
        min_part_fraction:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Min Part Fraction
          description: Parts with fewer than this fraction of the cloud's points are
            dropped.
          default: 0.05
        edges:
          type: boolean
          title: Edges
          description: 'A depth request: drop the object''s flying pixels, whose depth
            lies between their two neighbours'' along a row or a column and more than
            edge_jump from each (a reading mixing the object''s rim and the background;
            counts.removed_edge_points). Off by default: a clean image''s steep walls
            (inside a mug) pass the same test.'
          default: false
        edge_jump:
          type: number
          maximum: 0.5
          minimum: 0.001
          title: Edge Jump
          description: Depth difference to each neighbour (m) past which a pixel is
            flying.
          default: 0.01
        erode_mask:
          type: integer
          maximum: 10.0
          minimum: 0.0
          title: Erode Mask
          description: 'A depth request with a mask: the mask shrunk by this many
            pixels (each a step of its 4-neighbour erosion) before its pixels become
            the cloud, for a segmenter whose masks run a few pixels onto the table
            and the background (counts.removed_eroded_points). 0: off.'
          default: 0
        outliers:
          anyOf:
          - type: boolean
          - type: 'null'
          title: Outliers
          description: 'Statistical outlier removal (k = 16 neighbours, 2.5 σ; counts.removed_outlier_points);
            null: the service''s GDN_REMOVE_OUTLIERS (off by default).'
      additionalProperties: false
      type: object
      title: CleaningOptions
      description: 'The cloud''s cleaning before the model sees it (`gdn_inference.cleaning`):
        what a real

        depth camera and instance segmenter add to an object''s cloud. `counts` says
        what each

        stage dropped, `timings_ms.clean` what it took.'
    Counts:
      properties:
        sampled:
          type: integer
          title: Sampled
        rejected_table:
          type: integer
          title: Rejected Table
        rejected_collision:
          type: integer
          title: Rejected Collision
          description: Grasps past the table filter hitting the cloud.
        rejected_scene:
          type: integer
          title: Rejected Scene
          description: Grasps past the table and cloud filters hitting the scene points.
        rejected_score:
          type: integer
          title: Rejected Score
          description: Ranked grasps below min_score.
        rejected_approach:
          type: integer
          title: Rejected Approach
          description: Grasps past the table, collision, scene and score filters outside
            the approach_constraint.
        rejected_workspace:
          type: integer
          title: Rejected Workspace
          description: Grasps past those filters and the approach constraint whose
            grasp centre is outside the workspace.
        rounds:
          type: integer
          title: Rounds
          description: Sampling rounds run (more than 1 with min_grasps).
        cloud_points:
          type: integer
          title: Cloud Points
          description: 'Points of the object''s cloud as received (a depth image''s:
            after edges).'
          default: 0
        removed_eroded_points:
          type: integer
          title: Removed Eroded Points
          description: A depth mask's valid pixels the erosion dropped (cleaning.erode_mask).
          default: 0
        removed_edge_points:
          type: integer
          title: Removed Edge Points
          description: A depth image's flying pixels dropped (cleaning.edges).
          default: 0
        target_points:
          type: integer
          title: Target Points
          description: 'A target''s request: the view''s points taken as the object
            (0: none).'
          default: 0
        removed_table_points:
          type: integer
          title: Removed Table Points
          description: Cloud points dropped as the table's (cleaning.table_band).
          default: 0
        removed_outlier_points:
          type: integer
          title: Removed Outlier Points
          description: Cloud points dropped as outliers (cleaning.outliers).
          default: 0
        removed_detached_points:
          type: integer
          title: Removed Detached Points
          description: Cloud points of small detached parts dropped (cleaning.detached).
          default: 0
        returned:
          type: integer
          title: Returned
        refined:
          type: integer
          title: Refined
          description: Ranked grasps (past the table, collision and scene filters)
            that refine_steps moved; 0 without refinement.
          default: 0
      type: object
      required:
      - sampled
      - rejected_table
      - rejected_collision
      - rejected_scene
      - rejected_score
      - rejected_approach
      - rejected_workspace
      - rounds
      - returned
      title: Counts
    DepthInput:
      properties:
        image:
          type: string
          minLength: 4
          pattern: ^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{4}|[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)$
          title: Image
          description: 'base64 of the image: with encoding png16_mm a 16-bit grayscale
            PNG of depth in millimetres; with f32_m raw little-endian float32 metres,
            height × width row-major. 0 (and NaN) is no return.'
        encoding:
          type: string
          enum:
          - png16_mm
          - f32_m
          title: Encoding
          description: How `image` holds the depth.
        intrinsics:
          $ref: '#/components/schemas/DepthIntrinsics'
        mask:
          anyOf:
          - type: string
            minLength: 4
            pattern: ^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{4}|[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)$
          - $ref: '#/components/schemas/RunLengthMask'
          - type: 'null'
          title: Mask
          description: 'The target object''s pixels: base64 of a single-channel PNG
            of the image''s size (nonzero = object), or run lengths; null: every valid
            pixel.'
        max_depth:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Max Depth
          description: 'Drop pixels farther than this (m): the background behind the
            object, far flying pixels. null: no limit.'
        scene:
          type: boolean
          title: Scene
          description: 'Also take the valid pixels outside the mask (within max_depth)
            as the scene, as `scene_points` would send them: the other objects and
            the table, which grasps must not hit. Needs a mask; not with scene_points.'
          default: false
      additionalProperties: false
      type: object
      required:
      - image
      - encoding
      - intrinsics
      title: DepthInput
      description: 'A depth image to back-project (instead of points): the camera-frame
        cloud of its valid

        pixels (depth > 0 and finite, at most max_depth; inside the mask when one
        is given).'
    DepthIntrinsics:
      properties:
        fx:
          type: number
          maximum: 1000000.0
          minimum: 1.0
          title: Fx
          description: Focal length along u (pixels).
        fy:
          type: number
          maximum: 1000000.0
          minimum: 1.0
          title: Fy
          description: Focal length along v (pixels).
        cx:
          type: number
          maximum: 1000000.0
          minimum: -1000000.0
          title: Cx
          description: Principal point u (pixels).
        cy:
          type: number
          maximum: 1000000.0
          minimum: -1000000.0
          title: Cy
          description: Principal point v (pixels).
        width:
          type: integer
          minimum: 1.0
          title: Width
          description: Image columns.
        height:
          type: integer
          minimum: 1.0
          title: Height
          description: Image rows.
      additionalProperties: false
      type: object
      required:
      - fx
      - fy
      - cx
      - cy
      - width
      - height
      title: DepthIntrinsics
      description: 'Pinhole intrinsics of the depth image (pixels; `gdn_core.camera`:
        pixel (u, v) is column

        u, row v, its centre at (u, v); OpenCV''s optical frame, x right, y down,
        z forward).'
    ErrorDetail:
      properties:
        field:
          type: string
          title: Field
          description: Dotted path of the offending field, e.g. 'camera_pose'.
        reason:
          type: string
          title: Reason
      type: object
      required:
      - field
      - reason
      title: ErrorDetail
    ErrorResponse:
      properties:
        error:
          type: string
          title: Error
          description: 'What kind of error: invalid_request, too_large, busy, …'
        details:
          items:
            $ref: '#/components/schemas/ErrorDetail'
          type: array
          title: Details
      type: object
      required:
      - error
      title: ErrorResponse
    Grasp:
      properties:
        pose:
          items:
            items:
              type: number
            type: array
            maxItems: 4
            minItems: 4
          type: array
          maxItems: 4
          minItems: 4
          title: Pose
          description: T_base_hand, 4 × 4 row-major, panda_hand link frame.
        position:
          items:
            type: number
          type: array
          title: Position
          description: '[x, y, z] of the panda_hand origin, base frame.'
        quaternion:
          items:
            type: number
          type: array
          title: Quaternion
          description: '[x, y, z, w] orientation, base frame.'
        width:
          type: number
          title: Width
          description: 'Opening to approach with (m): twice the largest |y| (hand
            frame) of the observed points between the open fingers plus 1 cm of clearance,
            within [0, 0.08]; 0.08 (open) when none lies between them.'
        approach:
          items:
            type: number
          type: array
          title: Approach
          description: Unit approach vector (hand +z), base frame.
        grasp_centre:
          items:
            type: number
          type: array
          title: Grasp Centre
          description: '[x, y, z] of the point between the finger tips (hand origin
            + 0.105 m along the approach), base frame.'
        contact_points:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: Contact Points
          description: '[[x, y, z] left finger, [x, y, z] right finger], base frame:
            the observed points the closing fingers meet first; null when none lies
            between them.'
        score:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Score
          description: 'With ranking ''evaluator'': the calibrated probability that
            the grasp lifts the object (the physics test''s success). With ''heuristic'':
            a score in [0, 1], higher is better, not a probability.'
        rank:
          type: integer
          minimum: 1.0
          title: Rank
          description: 1 for the best grasp.
      type: object
      required:
      - pose
      - position
      - quaternion
      - width
      - approach
      - grasp_centre
      - contact_points
      - score
      - rank
      title: Grasp
    GraspRequest:
      oneOf:
      - properties:
          points:
            type: array
        required:
        - points
      - properties:
          points_b64:
            type: string
        required:
        - points_b64
      - properties:
          depth:
            type: object
        required:
        - depth
      not:
        anyOf:
        - allOf:
          - properties:
              scene_points:
                type: array
            required:
            - scene_points
          - properties:
              scene_points_b64:
                type: string
            required:
            - scene_points_b64
        - allOf:
          - properties:
              depth:
                properties:
                  scene:
                    const: true
                type: object
                required:
                - scene
            required:
            - depth
          - anyOf:
            - properties:
                scene_points:
                  type: array
              required:
              - scene_points
            - properties:
                scene_points_b64:
                  type: string
              required:
              - scene_points_b64
      properties:
        points:
          anyOf:
          - items:
              items:
                type: number
                minimum: -100.0
                maximum: 100.0
              type: array
              maxItems: 3
              minItems: 3
            type: array
            minItems: 64
            maxItems: 200000
          - type: 'null'
          title: Points
          description: 'Camera-frame points [[x, y, z], …] in metres (min_points to
            max_points, each coordinate within ±max_coordinate: 64 to 200 000 and
            ±100 m by default); exactly one of points, points_b64 (the fast path)
            and depth.'
        points_b64:
          anyOf:
          - type: string
            pattern: ^(?:[A-Za-z0-9+/]{16})*$
            minLength: 1024
            maxLength: 3200000
          - type: 'null'
          title: Points B64
          description: 'Instead of points, and the fast path: base64 of little-endian
            float32, n × 3 row-major (a quarter of the bytes of `points`, no per-number
            JSON parse).'
        depth:
          anyOf:
          - $ref: '#/components/schemas/DepthInput'
          - type: 'null'
          description: 'Instead of points: a depth image, its intrinsics and the object''s
            mask; the service back-projects it (as many valid pixels as points may
            be sent).'
        scene_points:
          anyOf:
          - items:
              items:
                type: number
                minimum: -100.0
                maximum: 100.0
              type: array
              maxItems: 3
              minItems: 3
            type: array
            minItems: 1
            maxItems: 500000
          - type: 'null'
          title: Scene Points
          description: 'Camera-frame points of the object''s surroundings (the other
            objects, the table), metres, 1 to the service''s max_scene_points: the
            guidance pushes grasps off them and the grasps that hit them are rejected
            (counts.rejected_scene). Those within 1 cm above the table plane are the
            table''s, which the table filter handles exactly. The model sees the object''s
            cloud alone. With table.estimate and no table.points, the table plane
            is fitted to them.'
        scene_points_b64:
          anyOf:
          - type: string
            pattern: ^(?:[A-Za-z0-9+/]{16})*$
            minLength: 16
            maxLength: 8000000
          - type: 'null'
          title: Scene Points B64
          description: 'Instead of scene_points: base64 of little-endian float32,
            n × 3 row-major.'
        camera_pose:
          anyOf:
          - prefixItems:
            - prefixItems:
              - type: number
              - type: number
              - type: number
              - type: number
                minimum: -100.0
                maximum: 100.0
              type: array
              maxItems: 4
              minItems: 4
            - prefixItems:
              - type: number
              - type: number
              - type: number
              - type: number
                minimum: -100.0
                maximum: 100.0
              type: array
              maxItems: 4
              minItems: 4
            - prefixItems:
              - type: number
              - type: number
              - type: number
              - type: number
                minimum: -100.0
                maximum: 100.0
              type: array
              maxItems: 4
              minItems: 4
            - const:
              - 0
              - 0
              - 0
              - 1
            type: array
            maxItems: 4
            minItems: 4
          - type: 'null'
          title: Camera Pose
          description: 'T_base_camera, 4 × 4 row-major rigid transform; default identity
            (the points are then already in the base frame). The last row is [0, 0,
            0, 1] and the translation within ±max_coordinate; that the rotation is
            orthonormal with det +1 (within pose_tolerance) a JSON Schema cannot state:
            the service checks it (422 camera_pose). The base frame''s +z points up:
            the model sees the cloud from the camera rolled upright about its optical
            axis (any roll gives the same grasps), and the table filter measures heights
            along +z.'
        num_grasps:
          type: integer
          minimum: 1.0
          title: Num Grasps
          description: Candidates sampled (at most the service's max_grasps).
          default: 100
          maximum: 1000
        top_k:
          type: integer
          minimum: 1.0
          title: Top K
          description: 'How many ranked grasps to return (≤ num_grasps: the service''s
            check, which a JSON Schema cannot state).'
          default: 10
          maximum: 1000
        sampler:
          $ref: '#/components/schemas/SamplerOptions'
        guidance:
          $ref: '#/components/schemas/GuidanceOptions'
        table:
          $ref: '#/components/schemas/TableOptions'
        cleaning:
          $ref: '#/components/schemas/CleaningOptions'
        ranking:
          anyOf:
          - type: string
            enum:
            - evaluator
            - heuristic
          - type: 'null'
          title: Ranking
          description: 'What ranks the grasps: the model''s learned evaluator (score
            = calibrated P(success)) or the hand-tuned heuristic (support × antipodal²
            × clearance); default the evaluator when the model has one (GET /v1/model:
            metadata.evaluator).'
        min_score:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Min Score
          description: Drop ranked grasps scoring below this (counts.rejected_score
            says how many).
          default: 0.0
        refine_steps:
          type: integer
          minimum: 0.0
          title: Refine Steps
          description: 'Refine the ranked grasps by this many steps of ascent on the
            learned evaluator''s log P(success) (central differences; at most 5 mm
            and 3° a step, a step taken only when it raises the score and the moved
            grasp passes the table, collision, scene, approach and workspace filters),
            then rank them again (counts.refined: how many moved; timings_ms.refine).
            0: off. At most the service''s max_refine_steps; needs the evaluator''s
            ranking. On held-out objects it raised the evaluator''s scores, not the
            physics success, and added ~100 ms a step (MODEL.md, ''Refinement'').'
          default: 0
          maximum: 5
        seed:
          anyOf:
          - type: integer
            maximum: 9007199254740991.0
            minimum: 0.0
          - type: 'null'
          title: Seed
          description: Same request + seed + model ⇒ the same grasps (0 to 2⁵³ − 1).
        approach_constraint:
          anyOf:
          - $ref: '#/components/schemas/ApproachConstraint'
          - type: 'null'
          description: Reject grasps whose approach is farther than max_angle_deg
            from direction (counts.rejected_approach).
        workspace:
          anyOf:
          - $ref: '#/components/schemas/Workspace'
          - type: 'null'
          description: Reject grasps whose grasp centre lies outside this box (counts.rejected_workspace).
        min_grasps:
          type: integer
          minimum: 0.0
          title: Min Grasps
          description: 'When fewer grasps survive, sample num_grasps more (up to the
            service''s max_sample_rounds rounds in all); 0: one round. At most top_k
            (the service''s check).'
          default: 0
          maximum: 1000
        target:
          anyOf:
          - $ref: '#/components/schemas/TargetOptions'
          - type: 'null'
          description: 'No instance mask: the cloud (points, or every valid pixel
            of depth) is the whole view, and the service takes as the object the connected
            part above the table (the table given, else fitted to the view) at this
            target; the rest of the view is the scene. counts.target_points says how
            many points it took. pixel and box need depth; not with depth.mask, depth.scene
            or scene points.'
      additionalProperties: false
      type: object
      title: GraspRequest
    GraspResponse:
      properties:
        grasps:
          items:
            $ref: '#/components/schemas/Grasp'
          type: array
          title: Grasps
        counts:
          $ref: '#/components/schemas/Counts'
        ranking:
          type: string
          enum:
          - evaluator
          - heuristic
          title: Ranking
          description: What ranked the grasps.
        sampler:
          $ref: '#/components/schemas/SamplerUsed'
        model:
          $ref: '#/components/schemas/ModelInfo'
        timings_ms:
          $ref: '#/components/schemas/Timings'
        reason:
          anyOf:
          - type: string
          - type: 'null'
          title: Reason
          description: Why no grasp, or fewer than min_grasps, is returned (the filters
            that rejected them); null otherwise.
      type: object
      required:
      - grasps
      - counts
      - ranking
      - sampler
      - model
      - timings_ms
      title: GraspResponse
    GuidanceOptions:
      properties:
        enabled:
          type: boolean
          title: Enabled
          description: Collision-cost guidance against the cloud.
          default: true
        steps_at_zero:
          type: integer
          maximum: 20.0
          minimum: 0.0
          title: Steps At Zero
          description: K extra denoising steps at i = 0.
          default: 3
        inner_steps:
          type: integer
          maximum: 20.0
          minimum: 1.0
          title: Inner Steps
          description: M gradient steps per denoising step.
          default: 2
        max_translation:
          type: number
          maximum: 0.2
          exclusiveMinimum: 0.0
          title: Max Translation
          description: Largest translation of one guidance step (m).
          default: 0.03
        max_rotation_deg:
          type: number
          maximum: 45.0
          minimum: 0.001
          title: Max Rotation Deg
          description: Largest rotation of one guidance step (degrees).
          default: 5.0
        margin:
          type: number
          maximum: 0.05
          minimum: 0.0
          title: Margin
          description: Safety margin of the sphere cost (m); the gripper spheres are
            already conservative (up to 4.6 mm into the closing region).
          default: 0.0
        evaluator_steps:
          anyOf:
          - type: integer
            maximum: 20.0
            minimum: 0.0
          - type: 'null'
          title: Evaluator Steps
          description: Steps up the learned evaluator's log P(success) at the sampling
            loop's last guidance calls (forward differences, at most 5 mm and 5° each;
            each one evaluator call of 7 × num_grasps poses). Default 1 where the
            model has an evaluator, else 0; more than 0 on a model without one is
            a 422 naming this field. Needs guidance.enabled.
      additionalProperties: false
      type: object
      title: GuidanceOptions
    ModelInfo:
      properties:
        name:
          type: string
          title: Name
        version:
          type: string
          title: Version
        sha256:
          type: string
          title: Sha256
      type: object
      required:
      - name
      - version
      - sha256
      title: ModelInfo
    RunLengthMask:
      properties:
        counts:
          items:
            type: integer
            minimum: 0.0
          type: array
          title: Counts
          description: 'Run lengths: background, object, background, …'
        order:
          type: string
          const: row-major
          title: Order
          description: Pixel order of the runs.
          default: row-major
      additionalProperties: false
      type: object
      required:
      - counts
      title: RunLengthMask
      description: 'A mask as run lengths over the pixels in row-major order (row
        0 left to right, then row

        1, …), alternating background and object and starting with background (a first
        count of 0

        when pixel (0, 0) is the object''s); the counts sum to width × height.'
    SamplerOptions:
      properties:
        method:
          type: string
          enum:
          - ddim
          - ddpm
          title: Method
          description: DDIM (fast) or ancestral DDPM.
          default: ddim
        steps:
          anyOf:
          - type: integer
            maximum: 1000.0
            minimum: 1.0
          - type: 'null'
          title: Steps
          description: 'DDIM: denoising steps (default 10). DDPM always runs the model''s
            N steps; a value other than N is an error.'
        temperature:
          anyOf:
          - type: number
            maximum: 1.0
            minimum: 0.0
          - type: 'null'
          title: Temperature
          description: 'Low-temperature α scaling the step covariance (DDPM, and DDIM
            when eta > 0). null: 0.5 for DDIM, tuned on the validation objects (MODEL.md);
            0.75 for DDPM, the paper''s.'
        eta:
          anyOf:
          - type: number
            maximum: 1.0
            minimum: 0.0
          - type: 'null'
          title: Eta
          description: 'DDIM η: 0 deterministic, 1 each jump''s DDPM posterior variance.
            null: 1 for GDN models (more successful grasps: MODEL.md), 0 for GDN-Euclidean,
            which samples DDIM deterministically only.'
      additionalProperties: false
      type: object
      title: SamplerOptions
    SamplerUsed:
      properties:
        method:
          type: string
          enum:
          - ddim
          - ddpm
          title: Method
        steps:
          type: integer
          title: Steps
          description: 'Denoising steps run (DDPM: the model''s N; a CVAE: 0).'
        eta:
          anyOf:
          - type: number
          - type: 'null'
          title: Eta
          description: DDIM η; null for DDPM.
        temperature:
          type: number
          title: Temperature
          description: Low-temperature α.
      type: object
      required:
      - method
      - steps
      - eta
      - temperature
      title: SamplerUsed
      description: The sampler the request ran, with the service's defaults filled
        in.
    TableOptions:
      not:
        anyOf:
        - allOf:
          - properties:
              height:
                type: number
            required:
            - height
          - properties:
              plane:
                type: object
            required:
            - plane
        - allOf:
          - properties:
              height:
                type: number
            required:
            - height
          - properties:
              estimate:
                const: true
            required:
            - estimate
        - allOf:
          - properties:
              plane:
                type: object
            required:
            - plane
          - properties:
              estimate:
                const: true
            required:
            - estimate
        - allOf:
          - properties:
              points:
                type: array
            required:
            - points
          - properties:
              points_b64:
                type: string
            required:
            - points_b64
      if:
        anyOf:
        - properties:
            points:
              type: array
          required:
          - points
        - properties:
            points_b64:
              type: string
          required:
          - points_b64
      then:
        properties:
          estimate:
            const: true
        required:
        - estimate
      properties:
        filter:
          type: boolean
          title: Filter
          description: Reject grasps whose gripper reaches the table.
          default: true
        guide:
          type: boolean
          title: Guide
          description: 'With guidance enabled: the table''s half-space cost joins
            the collision cost, pushing grasps off the table instead of leaving them
            to the filter.'
          default: true
        height:
          anyOf:
          - type: number
            minimum: -100.0
            maximum: 100.0
          - type: 'null'
          title: Height
          description: 'z of a horizontal table plane in the base frame (m), within
            ±max_coordinate; null: the lowest base-frame z of the points (the object
            rests on the table).'
        plane:
          anyOf:
          - $ref: '#/components/schemas/TablePlaneOptions'
          - type: 'null'
          description: 'Instead of height: a table plane of any tilt (within 30° of
            level).'
        estimate:
          type: boolean
          title: Estimate
          description: 'Instead of height: fit the plane (RANSAC) to `table.points`
            (or `table.points_b64`), points of the table seen by the camera, or without
            them to the request''s scene points (`scene_points`, `depth.scene`); 422
            when they hold none (a geometric check, not the schema''s).'
          default: false
        points:
          anyOf:
          - items:
              items:
                type: number
                minimum: -100.0
                maximum: 100.0
              type: array
              maxItems: 3
              minItems: 3
            type: array
            minItems: 30
            maxItems: 200000
          - type: 'null'
          title: Points
          description: Camera-frame points of the table for `estimate` (30 to max_points,
            each coordinate within ±max_coordinate).
        points_b64:
          anyOf:
          - type: string
            pattern: ^(?:[A-Za-z0-9+/]{16})*$
            minLength: 480
            maxLength: 3200000
          - type: 'null'
          title: Points B64
          description: 'Instead of table.points: base64 of little-endian float32,
            n × 3.'
        margin:
          type: number
          maximum: 0.1
          minimum: 0.0
          title: Margin
          description: Clearance the gripper's collision hulls (the meshes PyBullet
            collides, without its 1 mm margin) keep above it (m).
          default: 0.001
      additionalProperties: false
      type: object
      title: TableOptions
    TablePlaneOptions:
      properties:
        normal:
          items:
            type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Normal
          description: 'Unit normal [x, y, z] of the table plane in the base frame,
            pointing up (within 30° of +z). Unit length and the tilt are the service''s
            checks (a JSON Schema cannot state them): 422 table.plane.normal.'
        offset:
          type: number
          title: Offset
          description: 'The plane is {x : normal · x = offset} in the base frame (m),
            within ±max_coordinate.'
          minimum: -100.0
          maximum: 100.0
      additionalProperties: false
      type: object
      required:
      - normal
      - offset
      title: TablePlaneOptions
    TargetOptions:
      oneOf:
      - properties:
          pixel:
            type: array
        required:
        - pixel
      - properties:
          box:
            type: array
        required:
        - box
      - properties:
          point:
            type: array
        required:
        - point
      properties:
        pixel:
          anyOf:
          - items:
              type: number
            type: array
            maxItems: 2
            minItems: 2
          - type: 'null'
          title: Pixel
          description: '[u, v]: a pixel of the object in the depth image (column,
            row).'
        box:
          anyOf:
          - items:
              type: number
            type: array
            maxItems: 4
            minItems: 4
          - type: 'null'
          title: Box
          description: '[u_min, v_min, u_max, v_max]: a box around the object in the
            depth image (pixels); the part with the most points inside it.'
        point:
          anyOf:
          - items:
              type: number
            type: array
            maxItems: 3
            minItems: 3
          - type: 'null'
          title: Point
          description: '[x, y, z]: a point on the object, base frame (m).'
        reach:
          type: number
          maximum: 0.5
          exclusiveMinimum: 0.0
          title: Reach
          description: 'With point: how near it a point of the view must lie (m).'
          default: 0.02
      additionalProperties: false
      type: object
      title: TargetOptions
      description: 'A mask-free request''s object: the service segments it from the
        whole view (the table

        plane, then the connected part at the target; `gdn_inference.segment`).'
    Timings:
      properties:
        preprocess:
          type: number
          title: Preprocess
        encode:
          type: number
          title: Encode
        denoise:
          type: number
          title: Denoise
        guidance:
          type: number
          title: Guidance
        filter:
          type: number
          title: Filter
        total:
          type: number
          title: Total
        refine:
          type: number
          title: Refine
          description: Refinement (refine_steps); 0 without.
          default: 0.0
        clean:
          type: number
          title: Clean
          description: The cloud's cleaning (`cleaning`).
          default: 0.0
      type: object
      required:
      - preprocess
      - encode
      - denoise
      - guidance
      - filter
      - total
      title: Timings
    Workspace:
      properties:
        min:
          items:
            type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Min
          description: '[x, y, z] lower corner of the box, base frame (m).'
        max:
          items:
            type: number
          type: array
          maxItems: 3
          minItems: 3
          title: Max
          description: '[x, y, z] upper corner of the box, base frame (m); ≥ min on
            every axis.'
      additionalProperties: false
      type: object
      required:
      - min
      - max
      title: Workspace
  securitySchemes:
    HTTPBearer:
      type: http
      description: '`Authorization: Bearer <key>`, needed on /v1/* when the server
        sets GDN_API_KEYS (health and metrics stay open).'
      scheme: bearer
