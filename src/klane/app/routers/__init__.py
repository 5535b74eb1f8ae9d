"""The app's JSON/binary API (``/api/...``), one router per resource. Frames are named by ts, sequences by name;
every path comes from the dataset index and is checked to resolve inside the data root. Every save names the
version it was based on.

Endpoints (all JSON unless said):
    GET  /api/info                                   dataset summary, model, vocabulary, colours   (info)
    GET  /api/frames?split=&seq=&cond=&offset=&limit= one page of the (filtered) frame list         (frames)
    GET  /api/frames/{ts}                            one frame: files, conditions, calibration, versions
    GET  /api/frames/{ts}/bev.png                    BEV labelling view (1152 x 576 PNG)
    GET  /api/frames/{ts}/camera.jpg                 front camera image
    GET  /api/frames/{ts}/points.bin                 float32 x, y, z, intensity per point (little endian)
    GET  /api/frames/{ts}/label                      label (flat 144 x 150) + editable polylines + version (labels)
    PUT  /api/frames/{ts}/label                      save polylines -> bev_tensor_label + bev_image_label
    GET  /api/frames/{ts}/start?source=             lanes to start from: previous/next labelled frame, model  (start)
    POST /api/label/preview                          polylines -> the 144 x 150 label (nothing written)
    GET  /api/models                                 the model list, the active model, its timing  (predictions)
    PUT  /api/models/active                          choose the active model {"id"} (loaded on first use)
    GET  /api/frames/{ts}/prediction                 conf/cls maps, lanes, precision/recall/F1, model time
    POST /api/score                                  score the active model on the filtered labelled frames
    GET  /api/score                                  that job's progress and result
    GET  /api/frames/{ts}/explain?row=&col=          Explain pictures (PNG, base64) for a query cell
    GET  /api/frames/{ts}/conditions                 the test frame's description line + version  (conditions)
    PUT  /api/frames/{ts}/conditions                 replace that line only
    GET  /api/descriptions                           the whole description_frames_test.txt + version (descriptions)
    POST /api/descriptions/check                     a draft's problems (nothing written)
    PUT  /api/descriptions                           save the whole file (numbered backup of the previous one)
    GET  /api/sequences/{seq}/calib                  calib_seq.txt values + version                (calib)
    PUT  /api/sequences/{seq}/calib                  save (previous file kept as calib_seq.txt.<n>.bak)
    GET  /api/review                                 review states: counts per sequence, frames reviewed  (review)
    GET  /api/frames/{ts}/review                     one frame's review state + its label version
    PUT  /api/frames/{ts}/review                     set it {"state", "base_version"} (reviewed, needs-fix, labelled)
    POST /api/split                                  frames into the test split with conditions, or back (split)
    GET  /api/frames/{ts}/ego?from=TS                the ego motion: 3 x 3 transform of frame TS's points into ts (motion)
    GET  /api/frames/{ts}/bev_accum.png?n=&style=    the BEV of ts and n frames each side registered into ts by the ego motion
"""

from __future__ import annotations

from klane.app.routers import (
    calib,
    conditions,
    descriptions,
    frames,
    info,
    labels,
    motion,
    predictions,
    review,
    split,
    start,
)

ROUTERS = [
    info.router,
    frames.router,
    labels.router,
    start.router,
    predictions.router,
    conditions.router,
    descriptions.router,
    calib.router,
    review.router,
    split.router,
    motion.router,
]
