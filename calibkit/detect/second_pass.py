"""The rectified second pass: a session's images searched again through a model of the lens.

`search_missed` is the one pass, for `calibrate` (through its first model, over the off-axis
angles its corners cover) and for `detect --model` (through a model file, over its field of
view). It searches the images with no board, the partial checkerboard views whose whole board
may lie in the image, and, given the rays of a marker view's missing corners, the marker views
that may gain a corner; it returns their new results. Pixels: (x = column, y = row), 0-based.
"""

import hashlib
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..images import decode_gray
from ..pool import thread_count
from .cache import from_entry, load_rectified, save_rectified, to_entry
from .partial import lattice_ab
from .rectified import (CROP_SLACK, DETECTOR_REACH_PX, TABLE_STEP_PX, detect_board_plane, detect_rectified, holds,
                        lattice_projector, LazyTables, marker_crop, rectified_cameras, rectified_views, remap_tables,
                        sees)
from .refine import local_square_px
from .session import image_name


def _board_at_places(model, r, board) -> list | None:
    """[(N, 2) px] the whole board's corners at each place on the board a partial view's lattice
    can have, through the board pose its corners fit under the model (`rectified.lattice_projector`;
    NaN rows beyond the lens's view), or None when no pose fits."""
    project = lattice_projector(model, r.corners, r.lattice, board)
    if project is None:
        return None
    y, x = np.divmod(np.arange(board.n_corners), board.cols)
    return [project(np.column_stack(lattice_ab(p, r.lattice["size"], x, y))) for p in r.lattice["placements"]]


def _reaches_beyond(model, r, board, places) -> bool:
    """Whether a partial view's board, at every place on it its lattice can have (`places`, from
    `_board_at_places`), has a corner beyond the image (or the lens's view) by more than half its
    square: then no detector can find the whole board in it, and the rectified search is not run."""
    if places is None:
        return False
    w, h = model.image_size
    margin = 0.5 * float(np.nanmedian(local_square_px(r.corners, board)))
    for q in places:
        with np.errstate(invalid="ignore"):
            beyond = ~np.isfinite(q).all(axis=1) | (q[:, 0] < -margin) | (q[:, 0] > w - 1 + margin) \
                | (q[:, 1] < -margin) | (q[:, 1] > h - 1 + margin)
        if not beyond.any():
            return False
    return True


def _in_image(model, points) -> np.ndarray:
    """(4 M', 3) of markers' camera-frame corners (4 M, 3), 4 a marker: those whose four corners the model
    puts inside the image (a marker cut by its edge, or beyond the lens's view, decodes in no view)."""
    p = np.asarray(points, np.float64).reshape(-1, 4, 3)
    q = model.world2cam(p.reshape(-1, 3)).reshape(-1, 4, 2)
    w, h = model.image_size
    with np.errstate(invalid="ignore"):
        inside = (np.isfinite(q).all(axis=2) & (q >= 0).all(axis=2) & (q[..., 0] <= w - 1) & (q[..., 1] <= h - 1))
    return p[inside.all(axis=1)].reshape(-1, 3)


def search_missed(model, results, session, *, theta_range=None, facing=0, missing_rays=None, log=None,
                  use_cache=True, record=None) -> dict:
    """{image: ImageCorners} for the images of `session` that `results` (the first pass) found no
    board in, searched again in rectified views through `model` over theta_range (rad, off-axis;
    default the model's field of view), and the partial checkerboard views whose whole board may
    lie in the image (`_reaches_beyond`), replaced when the search finds the whole board: first
    in a view of the board's own plane through the partial view's pose
    (`rectified.detect_board_plane`), accepted at once with every corner, else the rectified
    views that hold the whole board at one of its places (`rectified.holds`) too, the one with
    more corners kept.

    facing : +1 / -1, the side the boards show (`rectified.pose_fit`), 0 unknown.
    missing_rays : marker boards, {image: (M, 3) camera-frame points of the markers that could
        add a corner to a found view, or None to search the view whole; those the model puts
        beyond the image are left out}: such a view is searched
        through the virtual cameras that see those points only, and replaced when the search
        identifies more corners; a found view not in it (or with no points), or whose points no
        virtual camera can show a marker of whole, is skipped. Of each virtual view only the part
        that can show one of those markers is rendered (`rectified.marker_crop`), for that image alone.
    Cached (cache.load_rectified) per image bytes, model and search range. record : an optional
    dict filled with what the pass did (searched, skipped found views, found, seconds; views and
    megapixels: the virtual views rendered, crops counted at their own size)."""
    t0 = time.perf_counter()
    record = {} if record is None else record
    board = session.board
    same = [r for r in results if r.image_size == tuple(model.image_size)]
    missed = [r for r in same if r.status == "not_found"]
    # a partial view: where its whole board would be, at each place its lattice can have
    places = {r.image: _board_at_places(model, r, board) for r in same if r.status == "found" and r.detector == "partial"}
    missed += [r for r in same if r.image in places and not _reaches_beyond(model, r, board, places[r.image])]
    where = {k: v if v is None else _in_image(model, v) for k, v in (missing_rays or {}).items()}
    lo, hi = (0.0, float(model.theta_max)) if theta_range is None else (float(t) for t in theta_range)
    cams = []
    complete, crops = 0, {}
    if board.self_identifying:  # rectified views decode markers the rim hid
        partial = [r for r in same if r.status == "found" and r.image in where
                   and (where[r.image] is None or len(where[r.image]))]
        cams = rectified_cameras(model, (lo, hi)) if partial else []
        # each found view's crops of the virtual views that can show one of its missing markers: none, no search
        crops = {r.image: [c for c in (marker_crop(cam, where[r.image]) for cam in cams if sees(cam, where[r.image]))
                           if c is not None] for r in partial if where[r.image] is not None}
        partial = [r for r in partial if crops.get(r.image, True)]
        complete = sum(r.status == "found" for r in same) - len(partial)
        missed += partial
    record.update(searched=[r.image for r in missed], skipped=complete, found=[], seconds=0.0, views=0,
                  megapixels=0.0)
    if not missed:
        record.update(seconds=time.perf_counter() - t0)
        return {}
    (log or (lambda m: None))(f"rectified search in {len(missed)} image(s)"
                              f"{'' if board.self_identifying else ' without a board'}, "
                              f"{np.degrees(lo):.0f}..{np.degrees(hi):.0f} deg off-axis")
    cams = cams or rectified_cameras(model, (lo, hi))
    tables = {}  # a camera's remap tables (LazyTables), built when a search first needs them: they cost seconds

    def views_for(image):
        """The cameras that can add to `image`: for a marker view, those that see a missing marker,
        cropped to where those markers can be (tables None: built for this image when searched); for
        a partial view, those that hold its whole board at one of its places; else all."""
        if image in crops:
            return [(c, None) for c in crops[image]]
        rays = where.get(image)
        whole = [model.cam2world(q) for q in places[image]] if places.get(image) is not None else None
        use = [k for k, c in enumerate(cams) if (rays is None or sees(c, rays))
               and (whole is None or any(holds(c, v) for v in whole))]
        new = [k for k in use if k not in tables]
        if board.self_identifying:  # nearly every view is decoded: their tables now, a thread per core
            tables.update(zip(new, (t for _, t in rectified_views(model, cameras=[cams[k] for k in new]))))
        else:  # a checkerboard's search stops at its first board: tables as it reaches them, shared
            tables.update((k, LazyTables(model, cams[k])) for k in new)
        return [(cams[k], tables[k]) for k in use]

    paths = {image_name(session, p): p for p in session.images}
    cache = load_rectified(session, board) if use_cache else {}
    setting = np.concatenate([model.params, [lo, hi, facing, TABLE_STEP_PX, CROP_SLACK, DETECTOR_REACH_PX]]).tobytes()

    def plane_or_cached(r):
        """(board-plane result or None, cache key or None, cached result or None, the decoded image when a
        partial view's plane needed it) of one image: key None when the plane held every corner."""
        data = Path(paths[r.image]).read_bytes()
        gray = plane = None
        if r.detector == "partial":  # its own plane first: one small view, where the board is a flat grid
            gray = decode_gray(data)[0]
            plane = detect_board_plane(gray, board, model, r, facing)
            if plane.status == "found" and not plane.dropped:  # every corner: no view can add one
                return plane, None, None, None
        key = hashlib.sha256(data + setting).hexdigest()
        return plane, key, (from_entry(r.image, cache[key], board.n_corners) if key in cache else None), gray

    def search(job):
        r, gray = job  # an image is decoded once: here unless its plane was searched
        gray = decode_gray(Path(paths[r.image]).read_bytes())[0] if gray is None else gray
        cameras = [(c, remap_tables(model, c) if t is None else t) for c, t in views[r.image]]
        return detect_rectified(gray, board, model, r.image, facing=facing, cameras=cameras)

    # OpenCV's detectors release the GIL: an image a thread, a thread per core, results in the images' order
    with ThreadPoolExecutor(thread_count(len(missed))) as ex:
        first = list(ex.map(plane_or_cached, missed))
        todo = [(r, f[3]) for r, f in zip(missed, first) if f[1] is not None and f[2] is None]
        views = {r.image: views_for(r.image) for r, _ in todo}
        fresh = dict(zip([r.image for r, _ in todo], ex.map(search, todo)))
    # the views rendered: a checkerboard's search stops at its first board, and only the views it
    # reached have their (lazy) tables
    shown = [c for r, _ in todo for c, t in views[r.image] if not isinstance(t, LazyTables) or t.built]
    record.update(views=len(shown), megapixels=sum(float(np.prod(c.size if c.roi is None else
                                                                 np.subtract(c.roi[2:], c.roi[:2]))) for c in shown) / 1e6)
    out, changed = {}, False
    for r, (plane, key, got, _) in zip(missed, first):
        if key is None:  # the board plane held every corner
            out[r.image] = plane
            continue
        if got is None:
            got = fresh[r.image]
            cache[key], changed = to_entry(got, key), True
        if plane is not None and plane.status == "found" and not (got.status == "found" and got.n_used > plane.n_used):
            got = plane  # the board-plane view kept more of the board's corners (or the views found none)
        if r.status == "found":  # a marker board's or a partial view: replaced by a rectified one with more corners
            if got.status == "found" and got.n_used > r.n_used:
                out[r.image] = got
            continue
        out[r.image] = got if got.status == "found" else replace(r, reason=f"{r.reason}; rectified: {got.reason}")
    if use_cache and changed:
        save_rectified(session, board, cache)
    record.update(found=sorted(k for k, v in out.items() if v.status == "found" and v.detector == "rectified"),
                  seconds=time.perf_counter() - t0)
    return out
