components:
  schemas:
    Detection:
      properties:
        box_xyxy:
          description: Axis-aligned box (x_min, y_min, x_max, y_max) in pixels of the original image.
          items:
            type: number
          maxItems: 4
          minItems: 4
          title: Box Xyxy
          type: array
        center_px:
          description: The object origin projected into the original image with the request's K, (u, v)
            in pixels.
          items:
            type: number
          maxItems: 2
          minItems: 2
          title: Center Px
          type: array
        class_id:
          description: Class index into the model's class list (0-based).
          title: Class Id
          type: integer
        depth_m:
          description: Depth of the object origin along the optical axis (t_z), in metres.
          title: Depth M
          type: number
        label:
          description: Class name.
          title: Label
          type: string
        obj_id:
          anyOf:
          - type: integer
          - type: 'null'
          description: BOP object id of the class, when the engine knows it (null otherwise).
          title: Obj Id
        quaternion_xyzw:
          description: The same rotation as a unit quaternion in (x, y, z, w) order, scalar last, w >=
            0.
          items:
            type: number
          maxItems: 4
          minItems: 4
          title: Quaternion Xyzw
          type: array
        rotation:
          description: 'Rotation matrix R (3x3, row-major: a list of 3 rows) mapping object-model coordinates
            to the OpenCV camera frame (x right, y down, z forward), BOP''s cam_R_m2c.'
          items:
            items:
              type: number
            type: array
          title: Rotation
          type: array
        score:
          description: Detection confidence in [0, 1] (sigmoid of the class logit).
          title: Score
          type: number
        translation_m:
          description: Translation t of the object-model origin in the OpenCV camera frame, in metres.
          items:
            type: number
          maxItems: 3
          minItems: 3
          title: Translation M
          type: array
      required:
      - class_id
      - label
      - score
      - box_xyxy
      - rotation
      - quaternion_xyzw
      - translation_m
      - center_px
      - depth_m
      title: Detection
      type: object
    ErrorResponse:
      properties:
        error:
          description: What was wrong, in one line.
          title: Error
          type: string
        field:
          anyOf:
          - type: string
          - type: 'null'
          description: The request field at fault, when there is one.
          title: Field
        request_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Request Id
      required:
      - error
      title: ErrorResponse
      type: object
    ImageSize:
      properties:
        height:
          description: Original image height in pixels.
          title: Height
          type: integer
        width:
          description: Original image width in pixels.
          title: Width
          type: integer
      required:
      - width
      - height
      title: ImageSize
      type: object
    ModelInfo:
      properties:
        batch_max_size:
          description: Requests one engine call may take (1 in parallel mode).
          title: Batch Max Size
          type: integer
        class_names:
          items:
            type: string
          title: Class Names
          type: array
        engine_mode:
          description: 'How engine calls share the cores, as chosen at start-up: micro-batches, or one
            single-threaded call per request, several at once.'
          enum:
          - batch
          - parallel
          title: Engine Mode
          type: string
        format_version:
          title: Format Version
          type: string
        input_height:
          description: Network input height in pixels.
          title: Input Height
          type: integer
        input_width:
          description: Network input width in pixels.
          title: Input Width
          type: integer
        max_concurrency:
          description: Engine calls that may run at once.
          title: Max Concurrency
          type: integer
        model_name:
          title: Model Name
          type: string
        model_version:
          title: Model Version
          type: string
        num_select:
          description: Detections the engine returns per image before thresholding.
          title: Num Select
          type: integer
        objects:
          description: 'One entry per class, in class-index order: BOP object id and model box when known.'
          items:
            $ref: '#/components/schemas/ModelObject'
          title: Objects
          type: array
        onnxruntime_version:
          title: Onnxruntime Version
          type: string
        providers:
          description: onnxruntime execution providers in use, in priority order.
          items:
            type: string
          title: Providers
          type: array
        score_threshold:
          description: 'The engine''s default score threshold: what a request without score_threshold
            gets.'
          title: Score Threshold
          type: number
        service_version:
          title: Service Version
          type: string
        suppress_duplicates:
          description: Whether a request without suppress_duplicates has its duplicates suppressed.
          title: Suppress Duplicates
          type: boolean
      required:
      - model_name
      - model_version
      - format_version
      - class_names
      - input_height
      - input_width
      - num_select
      - score_threshold
      - suppress_duplicates
      - objects
      - providers
      - onnxruntime_version
      - service_version
      - engine_mode
      - batch_max_size
      - max_concurrency
      title: ModelInfo
      type: object
    ModelMetadata:
      properties:
        inputs:
          items:
            $ref: '#/components/schemas/TensorMetadata'
          title: Inputs
          type: array
        name:
          title: Name
          type: string
        outputs:
          items:
            $ref: '#/components/schemas/TensorMetadata'
          title: Outputs
          type: array
        parameters:
          anyOf:
          - $ref: '#/components/schemas/ModelObjectParameters'
          - type: 'null'
          description: Class names, the default score threshold, and object ids and box sizes per class.
        platform:
          title: Platform
          type: string
        versions:
          items:
            type: string
          title: Versions
          type: array
      required:
      - name
      - versions
      - platform
      - inputs
      - outputs
      title: ModelMetadata
      type: object
    ModelObject:
      description: 'What the engine knows about one class''s object; the object fields are null when it
        was exported

        without object metadata.'
      properties:
        box_min_m:
          anyOf:
          - items:
              type: number
            maxItems: 3
            minItems: 3
            type: array
          - type: 'null'
          description: Min corner (x, y, z) of the object's axis-aligned box in its model frame, metres.
          title: Box Min M
        box_size_m:
          anyOf:
          - items:
              type: number
            maxItems: 3
            minItems: 3
            type: array
          - type: 'null'
          description: Edge lengths (x, y, z) of the object's axis-aligned box in its model frame, metres.
          title: Box Size M
        class_id:
          description: Class index (0-based).
          title: Class Id
          type: integer
        diameter_m:
          anyOf:
          - type: number
          - type: 'null'
          description: Object diameter (largest point distance), metres.
          title: Diameter M
        label:
          description: Class name.
          title: Label
          type: string
        obj_id:
          anyOf:
          - type: integer
          - type: 'null'
          description: BOP object id of the class, when known.
          title: Obj Id
      required:
      - class_id
      - label
      title: ModelObject
      type: object
    ModelObjectParameters:
      description: 'A TinyDETR-Pose extension of the KServe model metadata; the object fields are omitted
        when the

        engine does not know its objects.'
      properties:
        class_names:
          description: Class names in class-index order.
          items:
            type: string
          title: Class Names
          type: array
        obj_ids:
          anyOf:
          - items:
              type: integer
            type: array
          - type: 'null'
          description: BOP object id per class index.
          title: Obj Ids
        object_box_min_m:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          description: 'Per class: min corner (x, y, z) of the object''s box in its model frame, metres.'
          title: Object Box Min M
        object_box_size_m:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          description: 'Per class: edge lengths (x, y, z) of the object''s box in its model frame, metres.'
          title: Object Box Size M
        score_threshold:
          description: The engine's default score threshold.
          title: Score Threshold
          type: number
      required:
      - class_names
      - score_threshold
      title: ModelObjectParameters
      type: object
    PredictResponse:
      properties:
        camera_frame:
          default: opencv_camera
          description: 'Frame of all poses: OpenCV camera (x right, y down, z forward).'
          title: Camera Frame
          type: string
        detections:
          description: Objects above the score threshold, best first.
          items:
            $ref: '#/components/schemas/Detection'
          title: Detections
          type: array
        image:
          $ref: '#/components/schemas/ImageSize'
        model_name:
          title: Model Name
          type: string
        model_version:
          title: Model Version
          type: string
        request_id:
          description: Identifier of this request (echoes X-Request-ID when given).
          title: Request Id
          type: string
        timings:
          $ref: '#/components/schemas/Timings'
      required:
      - request_id
      - model_name
      - model_version
      - image
      - timings
      - detections
      title: PredictResponse
      type: object
    ProbeResponse:
      properties:
        status:
          description: '''ok'' when alive/ready, else the reason.'
          title: Status
          type: string
      required:
      - status
      title: ProbeResponse
      type: object
    ServerMetadata:
      properties:
        extensions:
          items:
            type: string
          title: Extensions
          type: array
        name:
          title: Name
          type: string
        version:
          title: Version
          type: string
      required:
      - name
      - version
      - extensions
      title: ServerMetadata
      type: object
    TensorMetadata:
      properties:
        datatype:
          title: Datatype
          type: string
        name:
          title: Name
          type: string
        shape:
          description: Dimensions; -1 marks a variable one.
          items:
            type: integer
          title: Shape
          type: array
      required:
      - name
      - datatype
      - shape
      title: TensorMetadata
      type: object
    Timings:
      properties:
        decode_ms:
          description: Image decoding, milliseconds.
          title: Decode Ms
          type: number
        inference_ms:
          description: The engine call, milliseconds.
          title: Inference Ms
          type: number
        postprocess_ms:
          description: Thresholding and mapping back to the image, milliseconds.
          title: Postprocess Ms
          type: number
        preprocess_ms:
          description: Letterbox and normalisation, milliseconds.
          title: Preprocess Ms
          type: number
        queue_ms:
          description: Waiting for the engine (queue and micro-batch), milliseconds.
          title: Queue Ms
          type: number
        total_ms:
          description: Whole request inside the server, milliseconds.
          title: Total Ms
          type: number
      required:
      - decode_ms
      - preprocess_ms
      - queue_ms
      - inference_ms
      - postprocess_ms
      - total_ms
      title: Timings
      type: object
  securitySchemes:
    APIKeyHeader:
      in: header
      name: X-API-Key
      type: apiKey
info:
  description: 6DoF object pose estimation from one RGB frame and its camera intrinsics. Poses are in
    the OpenCV camera frame (x right, y down, z forward), translations in metres, quaternions (x, y, z,
    w).
  title: TinyDETR-Pose
  version: 0.1.0
openapi: 3.1.0
paths:
  /healthz:
    get:
      operationId: healthz_healthz_get
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ProbeResponse'
          description: Successful Response
      summary: Liveness
  /metrics:
    get:
      operationId: metrics_metrics_get
      responses:
        '200':
          content:
            text/plain:
              schema:
                type: string
          description: Successful Response
      summary: Prometheus metrics
  /predict:
    post:
      operationId: predict_predict_post
      requestBody:
        content:
          application/json:
            schema:
              additionalProperties: false
              anyOf:
              - properties:
                  K:
                    type: 'null'
                  cx:
                    type: number
                  cy:
                    type: number
                  fx:
                    type: number
                  fy:
                    type: number
                required:
                - fx
                - fy
                - cx
                - cy
                title: fx, fy, cx and cy
              - properties:
                  K:
                    type: array
                  cx:
                    type: 'null'
                  cy:
                    type: 'null'
                  fx:
                    type: 'null'
                  fy:
                    type: 'null'
                required:
                - K
                title: K
              description: The application/json form of /predict, for clients that cannot send multipart.
              properties:
                K:
                  anyOf:
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - maxItems: 3
                      minItems: 3
                      prefixItems:
                      - exclusiveMinimum: 0.0
                        type: number
                      - type: number
                      - type: number
                      type: array
                    - maxItems: 3
                      minItems: 3
                      prefixItems:
                      - const: 0
                      - exclusiveMinimum: 0.0
                        type: number
                      - type: number
                      type: array
                    - maxItems: 3
                      minItems: 3
                      prefixItems:
                      - const: 0
                      - const: 0
                      - const: 1
                      type: array
                    type: array
                  - type: 'null'
                  description: 'Instead of fx..cy: the intrinsics as a 3x3 row-major array (pixels); its
                    principal point at most one image size outside the image (a 422 otherwise); its focal
                    lengths 0.02 to 1000 times the image''s width (fx) or height (fy), a 422 otherwise;
                    its skew at most fx.'
                  title: K
                all_labels:
                  anyOf:
                  - type: boolean
                  - type: 'null'
                  description: List an object under every class scoring above the threshold (DETR's top-k
                    over query x class pairs) instead of once, under its best class (the default); suppresses
                    no duplicates.
                  title: All Labels
                classes:
                  anyOf:
                  - items:
                      anyOf:
                      - type: string
                      - type: integer
                    type: array
                  - type: 'null'
                  description: 'Keep only these classes: names or ids of the model''s classes (GET /v1/model);
                    any other is a 422.'
                  title: Classes
                cx:
                  anyOf:
                  - type: number
                  - type: 'null'
                  description: Principal point x in pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  title: Cx
                cy:
                  anyOf:
                  - type: number
                  - type: 'null'
                  description: Principal point y in pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  title: Cy
                fx:
                  anyOf:
                  - exclusiveMinimum: 0.0
                    type: number
                  - type: 'null'
                  description: Focal length x in pixels of the original image, 0.02 to 1000 times the
                    image's width (fx) or height (fy), a 422 otherwise.
                  title: Fx
                fy:
                  anyOf:
                  - exclusiveMinimum: 0.0
                    type: number
                  - type: 'null'
                  description: Focal length y in pixels of the original image, 0.02 to 1000 times the
                    image's width (fx) or height (fy), a 422 otherwise.
                  title: Fy
                image_base64:
                  description: 'The encoded image in base64, optionally as a data: URL. JPEG, PNG, BMP
                    or WebP; one that does not decode is a 400.'
                  format: byte
                  title: Image Base64
                  type: string
                max_detections:
                  anyOf:
                  - minimum: 1.0
                    type: integer
                  - type: 'null'
                  description: Keep at most this many detections.
                  title: Max Detections
                score_threshold:
                  anyOf:
                  - maximum: 1.0
                    minimum: 0.0
                    type: number
                  - type: 'null'
                  description: 'Keep detections with score >= this (0..1); default: the engine''s score_threshold
                    (GET /v1/model).'
                  title: Score Threshold
                suppress_duplicates:
                  anyOf:
                  - type: boolean
                  - type: 'null'
                  description: 'true: drop a detection when a higher-scoring one of the same class overlaps
                    its box (IoU above 0.5) or has its 3D centre within a quarter of the object''s diameter;
                    false: keep them; default: the server''s setting (GET /v1/model). all_labels=true
                    suppresses nothing.'
                  title: Suppress Duplicates
              required:
              - image_base64
              title: PredictJSONRequest
              type: object
          multipart/form-data:
            encoding:
              image:
                contentType: image/jpeg, image/png, image/bmp, image/webp
            schema:
              additionalProperties: false
              anyOf:
              - properties:
                  K: false
                required:
                - fx
                - fy
                - cx
                - cy
                title: fx, fy, cx and cy
              - properties:
                  cx: false
                  cy: false
                  fx: false
                  fy: false
                required:
                - K
                title: K
              properties:
                K:
                  description: 'Instead of fx..cy: 3x3 row-major JSON array (pixels); its principal point
                    at most one image size outside the image (a 422 otherwise); its focal lengths 0.02
                    to 1000 times the image''s width (fx) or height (fy), a 422 otherwise; its skew at
                    most fx.'
                  maxItems: 3
                  minItems: 3
                  prefixItems:
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - exclusiveMinimum: 0.0
                      type: number
                    - type: number
                    - type: number
                    type: array
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - const: 0
                    - exclusiveMinimum: 0.0
                      type: number
                    - type: number
                    type: array
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - const: 0
                    - const: 0
                    - const: 1
                    type: array
                  type: array
                all_labels:
                  description: 'true: list an object under every class above the threshold, not once under
                    its best (and suppress no duplicates).'
                  type: boolean
                classes:
                  description: 'Keep only these classes, comma-separated or a JSON list: names or ids
                    of the model''s classes (GET /v1/model); any other is a 422.'
                  type: string
                cx:
                  description: Principal point x, pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  type: number
                cy:
                  description: Principal point y, pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  type: number
                fx:
                  description: Focal length x, pixels of the original image, 0.02 to 1000 times the image's
                    width (fx) or height (fy), a 422 otherwise.
                  exclusiveMinimum: 0.0
                  type: number
                fy:
                  description: Focal length y, pixels of the original image, 0.02 to 1000 times the image's
                    width (fx) or height (fy), a 422 otherwise.
                  exclusiveMinimum: 0.0
                  type: number
                image:
                  description: 'The image file: JPEG, PNG, BMP or WebP; one that does not decode is a
                    400.'
                  format: binary
                  type: string
                max_detections:
                  description: Keep at most this many.
                  minimum: 1.0
                  type: integer
                score_threshold:
                  description: 'Keep detections with score >= this; default: the engine''s score_threshold
                    (GET /v1/model).'
                  maximum: 1.0
                  minimum: 0.0
                  type: number
                suppress_duplicates:
                  description: 'true: drop a detection when a higher-scoring one of the same class overlaps
                    its box (IoU above 0.5) or has its 3D centre within a quarter of the object''s diameter;
                    false: keep them; default: the server''s setting (GET /v1/model). all_labels=true
                    suppresses nothing.'
                  type: boolean
              required:
              - image
              type: object
        required: true
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PredictResponse'
          description: Successful Response
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Bad Request
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Request Entity Too Large
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unsupported Media Type
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unprocessable Entity
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Service Unavailable
      security:
      - APIKeyHeader: []
      - {}
      summary: Detect objects and estimate their 6DoF poses
  /predict/visualize:
    post:
      operationId: predict_visualize_predict_visualize_post
      requestBody:
        content:
          application/json:
            schema:
              additionalProperties: false
              anyOf:
              - properties:
                  K:
                    type: 'null'
                  cx:
                    type: number
                  cy:
                    type: number
                  fx:
                    type: number
                  fy:
                    type: number
                required:
                - fx
                - fy
                - cx
                - cy
                title: fx, fy, cx and cy
              - properties:
                  K:
                    type: array
                  cx:
                    type: 'null'
                  cy:
                    type: 'null'
                  fx:
                    type: 'null'
                  fy:
                    type: 'null'
                required:
                - K
                title: K
              description: The application/json form of /predict, for clients that cannot send multipart.
              properties:
                K:
                  anyOf:
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - maxItems: 3
                      minItems: 3
                      prefixItems:
                      - exclusiveMinimum: 0.0
                        type: number
                      - type: number
                      - type: number
                      type: array
                    - maxItems: 3
                      minItems: 3
                      prefixItems:
                      - const: 0
                      - exclusiveMinimum: 0.0
                        type: number
                      - type: number
                      type: array
                    - maxItems: 3
                      minItems: 3
                      prefixItems:
                      - const: 0
                      - const: 0
                      - const: 1
                      type: array
                    type: array
                  - type: 'null'
                  description: 'Instead of fx..cy: the intrinsics as a 3x3 row-major array (pixels); its
                    principal point at most one image size outside the image (a 422 otherwise); its focal
                    lengths 0.02 to 1000 times the image''s width (fx) or height (fy), a 422 otherwise;
                    its skew at most fx.'
                  title: K
                all_labels:
                  anyOf:
                  - type: boolean
                  - type: 'null'
                  description: List an object under every class scoring above the threshold (DETR's top-k
                    over query x class pairs) instead of once, under its best class (the default); suppresses
                    no duplicates.
                  title: All Labels
                classes:
                  anyOf:
                  - items:
                      anyOf:
                      - type: string
                      - type: integer
                    type: array
                  - type: 'null'
                  description: 'Keep only these classes: names or ids of the model''s classes (GET /v1/model);
                    any other is a 422.'
                  title: Classes
                cx:
                  anyOf:
                  - type: number
                  - type: 'null'
                  description: Principal point x in pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  title: Cx
                cy:
                  anyOf:
                  - type: number
                  - type: 'null'
                  description: Principal point y in pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  title: Cy
                fx:
                  anyOf:
                  - exclusiveMinimum: 0.0
                    type: number
                  - type: 'null'
                  description: Focal length x in pixels of the original image, 0.02 to 1000 times the
                    image's width (fx) or height (fy), a 422 otherwise.
                  title: Fx
                fy:
                  anyOf:
                  - exclusiveMinimum: 0.0
                    type: number
                  - type: 'null'
                  description: Focal length y in pixels of the original image, 0.02 to 1000 times the
                    image's width (fx) or height (fy), a 422 otherwise.
                  title: Fy
                image_base64:
                  description: 'The encoded image in base64, optionally as a data: URL. JPEG, PNG, BMP
                    or WebP; one that does not decode is a 400.'
                  format: byte
                  title: Image Base64
                  type: string
                max_detections:
                  anyOf:
                  - minimum: 1.0
                    type: integer
                  - type: 'null'
                  description: Keep at most this many detections.
                  title: Max Detections
                score_threshold:
                  anyOf:
                  - maximum: 1.0
                    minimum: 0.0
                    type: number
                  - type: 'null'
                  description: 'Keep detections with score >= this (0..1); default: the engine''s score_threshold
                    (GET /v1/model).'
                  title: Score Threshold
                suppress_duplicates:
                  anyOf:
                  - type: boolean
                  - type: 'null'
                  description: 'true: drop a detection when a higher-scoring one of the same class overlaps
                    its box (IoU above 0.5) or has its 3D centre within a quarter of the object''s diameter;
                    false: keep them; default: the server''s setting (GET /v1/model). all_labels=true
                    suppresses nothing.'
                  title: Suppress Duplicates
              required:
              - image_base64
              title: PredictJSONRequest
              type: object
          multipart/form-data:
            encoding:
              image:
                contentType: image/jpeg, image/png, image/bmp, image/webp
            schema:
              additionalProperties: false
              anyOf:
              - properties:
                  K: false
                required:
                - fx
                - fy
                - cx
                - cy
                title: fx, fy, cx and cy
              - properties:
                  cx: false
                  cy: false
                  fx: false
                  fy: false
                required:
                - K
                title: K
              properties:
                K:
                  description: 'Instead of fx..cy: 3x3 row-major JSON array (pixels); its principal point
                    at most one image size outside the image (a 422 otherwise); its focal lengths 0.02
                    to 1000 times the image''s width (fx) or height (fy), a 422 otherwise; its skew at
                    most fx.'
                  maxItems: 3
                  minItems: 3
                  prefixItems:
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - exclusiveMinimum: 0.0
                      type: number
                    - type: number
                    - type: number
                    type: array
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - const: 0
                    - exclusiveMinimum: 0.0
                      type: number
                    - type: number
                    type: array
                  - maxItems: 3
                    minItems: 3
                    prefixItems:
                    - const: 0
                    - const: 0
                    - const: 1
                    type: array
                  type: array
                all_labels:
                  description: 'true: list an object under every class above the threshold, not once under
                    its best (and suppress no duplicates).'
                  type: boolean
                classes:
                  description: 'Keep only these classes, comma-separated or a JSON list: names or ids
                    of the model''s classes (GET /v1/model); any other is a 422.'
                  type: string
                cx:
                  description: Principal point x, pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  type: number
                cy:
                  description: Principal point y, pixels of the original image, at most one image size
                    outside the image (a 422 otherwise).
                  type: number
                fx:
                  description: Focal length x, pixels of the original image, 0.02 to 1000 times the image's
                    width (fx) or height (fy), a 422 otherwise.
                  exclusiveMinimum: 0.0
                  type: number
                fy:
                  description: Focal length y, pixels of the original image, 0.02 to 1000 times the image's
                    width (fx) or height (fy), a 422 otherwise.
                  exclusiveMinimum: 0.0
                  type: number
                image:
                  description: 'The image file: JPEG, PNG, BMP or WebP; one that does not decode is a
                    400.'
                  format: binary
                  type: string
                max_detections:
                  description: Keep at most this many.
                  minimum: 1.0
                  type: integer
                score_threshold:
                  description: 'Keep detections with score >= this; default: the engine''s score_threshold
                    (GET /v1/model).'
                  maximum: 1.0
                  minimum: 0.0
                  type: number
                suppress_duplicates:
                  description: 'true: drop a detection when a higher-scoring one of the same class overlaps
                    its box (IoU above 0.5) or has its 3D centre within a quarter of the object''s diameter;
                    false: keep them; default: the server''s setting (GET /v1/model). all_labels=true
                    suppresses nothing.'
                  type: boolean
              required:
              - image
              type: object
        required: true
      responses:
        '200':
          content:
            image/jpeg:
              schema:
                format: binary
                type: string
          description: Successful Response
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Bad Request
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Request Entity Too Large
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unsupported Media Type
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unprocessable Entity
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Service Unavailable
      security:
      - APIKeyHeader: []
      - {}
      summary: The frame as JPEG with each object's 3D box and axes drawn
  /readyz:
    get:
      operationId: readyz_readyz_get
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ProbeResponse'
          description: Successful Response
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ProbeResponse'
          description: Service Unavailable
      summary: 'Readiness: engine loaded and warmed up'
  /v1/model:
    get:
      operationId: model_info_v1_model_get
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelInfo'
          description: Successful Response
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Service Unavailable
      security:
      - APIKeyHeader: []
      - {}
      summary: Model Info
  /v2:
    get:
      operationId: v2_server_v2_get
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ServerMetadata'
          description: Successful Response
      summary: V2 Server
      tags:
      - kserve-v2
  /v2/health/live:
    get:
      operationId: v2_live_v2_health_live_get
      responses:
        '200':
          description: 'True'
        '400':
          description: 'False'
      summary: V2 Live
      tags:
      - kserve-v2
  /v2/health/ready:
    get:
      operationId: v2_ready_v2_health_ready_get
      responses:
        '200':
          description: 'True'
        '400':
          description: 'False'
      summary: V2 Ready
      tags:
      - kserve-v2
  /v2/models/{model_name}:
    get:
      operationId: v2_model_v2_models__model_name__get
      parameters:
      - in: path
        name: model_name
        required: true
        schema:
          title: Model Name
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelMetadata'
          description: Successful Response
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Not Found
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unprocessable Entity
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Service Unavailable
      security:
      - APIKeyHeader: []
      - {}
      summary: V2 Model
      tags:
      - kserve-v2
  /v2/models/{model_name}/ready:
    get:
      operationId: v2_model_ready_v2_models__model_name__ready_get
      parameters:
      - in: path
        name: model_name
        required: true
        schema:
          title: Model Name
          type: string
      responses:
        '200':
          description: 'True'
        '400':
          description: 'False'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Not Found
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unprocessable Entity
      summary: V2 Model Ready
      tags:
      - kserve-v2
  /v2/models/{model_name}/versions/{model_version}:
    get:
      operationId: v2_model_version_v2_models__model_name__versions__model_version__get
      parameters:
      - in: path
        name: model_name
        required: true
        schema:
          title: Model Name
          type: string
      - in: path
        name: model_version
        required: true
        schema:
          title: Model Version
          type: string
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelMetadata'
          description: Successful Response
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Not Found
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Unprocessable Entity
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorResponse'
          description: Service Unavailable
      security:
      - APIKeyHeader: []
      - {}
      summary: V2 Model Version
      tags:
      - kserve-v2
