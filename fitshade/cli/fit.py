"""`fitshade fit`: read the images, fit each, print and write the records.

The images (files, folders' images, `--files-from` lists; `inputs`) are prepared
in threads ahead of the fits (`pipeline`), and the records come out in input
order as the fits finish. Images of one scene (the same size, with the sphere and
the light given) go to `fitshade.fit_batch` in chunks, padded to one size so that
every chunk runs one compiled program. The fits run in a thread of their own, a
chunk at a time in input order, so that the main thread reads and writes while
they run; a chunk's result comes to the host once, as NumPy, and its records are
made there too. Other images (a sphere or light to find, a model to
choose, a photo-sized image fitted on its binned pixels) are fitted one by one. A
bad file, one too large or one that runs out of memory is that file's error (exit
status 2), reported in one line; the others are still fitted, and `-o` gets
exactly this run's records.
"""

import concurrent.futures
import contextlib
import itertools
import json
import os
import sys
import time

from ..images.native_output import OUTPUT_LOCK, native_output_discarded
from . import kept_responses, light_list, progress
from .errors import (
    EXIT_BROKEN_PIPE,
    EXIT_OK,
    EXIT_UNCONVERGED,
    EXIT_USAGE,
    Failure,
    Interrupted,
    exception_text,
    report,
)
from .inputs import folder_failure, image_paths
from .interrupts import deferred, interruptible, signals_held, wait_for
from .jax_setup import cache_base, cache_disabled, configure_jax, unusable
from .output import Stdout, check_not_an_input, check_output, write_text_atomic
from .pipeline import Prepared
from .prepare import PreparedImage, prepare_image, read_mask
from .progress import Progress
from .records import (
    MICROFACET_NAMES,
    fit_record,
    fit_records,
    fitted,
    joint_record,
    joint_summary,
    json_float,
    microfacet_record,
    summary,
)

# A batched fit takes at most this many images, and at most this many bytes of
# pixels: it runs while the next chunk is read, and bounds the memory held.
CHUNK_IMAGES = 128
CHUNK_BYTES = 2**27


@contextlib.contextmanager
def _printing():
    """Output holds OUTPUT_LOCK (the threads reading images may be collecting
    what a decoder prints to the process's descriptors); a signal that comes
    meanwhile is raised once the lock is let go (`deferred`)."""
    with deferred(), OUTPUT_LOCK:
        yield


class _Run:
    """One `fit` command's state: the records so far, the failures, the output."""

    def __init__(self, args, total: int, lights=None):
        self.args = args
        self.lights = lights  # an `ImageLight` per input, or None
        self.stdout = Stdout()
        # The bar is cleared for a record only where the record goes to its terminal.
        self.shares_terminal = _is_terminal(sys.stdout)
        self.progress = Progress(total, progress.wanted(
            args.json, self.shares_terminal, _is_terminal(sys.stderr)))
        self.records: list[dict] = []
        self.bad = 0
        self.context = None  # the JAX objects, made when the first image is ready
        # One thread runs the fits, one group after another in input order.
        self.fitter = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="fitshade-fit")

    @property
    def finished(self) -> bool:
        """Nothing more to do for anyone: stdout's reader left (or stdout cannot
        be written) and there is no -o."""
        return ((self.stdout.broken or self.stdout.error is not None)
                and self.args.output is None)

    def fail(self, message: str) -> None:
        self.note(message)
        self.bad += 1
        self.progress.advance()

    def note(self, message: str) -> None:
        """Say `message` on stderr, where the image's record comes out."""
        with _printing():
            self.progress.clear()
            report(message)

    def emit(self, record: dict, text: str) -> None:
        """Print `record` (as `text`, made with `record_text`) and keep it: a
        record is kept exactly when it is printed."""
        with _printing():
            self.records.append(record)
            if self.shares_terminal:
                self.progress.clear()
            self.stdout.line(text)
        self.progress.advance()

    def show_progress(self) -> None:
        with _printing():
            self.progress.show("")

    def record_text(self, record: dict) -> str:
        return json.dumps(record) if self.args.json else summary(record)

    def fit_context(self) -> dict:
        if self.context is None:
            self.context = _fit_context(self.args)
        return self.context

    def status(self) -> int:
        if self.stdout.broken:
            return EXIT_BROKEN_PIPE
        if self.bad or self.stdout.error is not None:
            return EXIT_USAGE
        return EXIT_OK if all(fitted(r) for r in self.records) else EXIT_UNCONVERGED


def _is_terminal(stream) -> bool:
    """Whether `stream` is open on a terminal (a closed one is `None`)."""
    try:
        return stream is not None and stream.isatty()
    except (OSError, ValueError):
        return False


def fit_command(args) -> int:
    paths = image_paths(args.images, args.files_from)
    lights = light_list.image_lights(args, len(paths))
    if args.output is not None:
        check_output(args.output, "-o")
        listed = [args.files_from] if args.files_from not in (None, "-") else []
        listed += [f for f in (args.mask, args.lights, args.light_positions,
                               args.light_intensities) if f is not None]
        check_not_an_input(args.output, [*paths, *listed], "-o")
    # One mask for every image: read once, before any image.
    args.mask_pixels = (None if args.mask is None
                        else read_mask(args.mask, args.max_pixels))
    if args.free == "light" and not getattr(args, "joint", False):
        report("--free light refines each image's light within --joint "
               "(for one image: --light auto)")
        return EXIT_USAGE
    if getattr(args, "joint", False):
        return _joint_command(args, paths, lights)
    run = _Run(args, len(paths), lights)
    interrupted = None
    with interruptible():
        try:
            run.show_progress()
            # Decoders' and XLA's own messages stay off the terminal and the JSON.
            with native_output_discarded():
                _fit_all(run, paths)
        except Interrupted as signal:
            interrupted = signal
        finally:
            # After a signal the fit that runs is not waited for.
            run.fitter.shutdown(wait=interrupted is None, cancel_futures=True)
            with _printing():
                run.progress.clear()
        with signals_held():
            if args.output is not None:
                write_text_atomic(args.output,
                                  "".join(json.dumps(r) + "\n" for r in run.records))
            if interrupted is not None:
                report("interrupted")
    if interrupted is not None:
        return interrupted.status
    if run.stdout.error is not None:
        report(run.stdout.error)
    return run.status()


def _joint_command(args, paths, lights) -> int:
    """`fit --joint`: one material fitted to all the images, one record. Every
    image needs a light: its own (`--lights`, `--light-positions`) or one
    `--light X,Y,Z`; the sphere is the first image's."""
    one_light = args.light not in (None, "auto") or args.light_position is not None
    if not light_list.given(args) and not one_light:
        report("--joint needs a light per image (--lights FILE or "
               "--light-positions FILE) or one --light X,Y,Z")
        return EXIT_USAGE
    if args.free == "auto":
        report("--joint fits RGB colours (--free rgb or light), not --free auto")
        return EXIT_USAGE
    if args.model not in ("auto", "phong", "blinn"):
        report(f"--joint fits --model phong, blinn or auto, not {args.model}")
        return EXIT_USAGE
    if args.free == "light" and (args.light_positions is not None
                                 or args.light_position is not None):
        report("--free light refines directional lights (--lights or --light), "
               "not point lights")
        return EXIT_USAGE
    started = time.perf_counter()
    group, bad = [], 0
    with interruptible(), native_output_discarded():
        for path, light in zip(paths, lights or itertools.repeat(None)):
            try:
                group.append(_prepare(path, light, args))
            except Failure as failure:
                report(str(failure))
                bad += 1
        if not group:
            return EXIT_USAGE
        shapes = {p.loaded.shape for p in group}
        if len(shapes) > 1 or any(p.factor > 1 for p in group):
            report("--joint needs images of one size (and unbinned): got "
                   + ", ".join(f"{w}x{h}" for h, w in sorted(shapes)))
            return EXIT_USAGE
        record = _joint_record(group, args, started)
    stdout = Stdout()
    stdout.line(json.dumps(record) if args.json else joint_summary(record))
    if args.output is not None:
        write_text_atomic(args.output, json.dumps(record) + "\n")
    if stdout.broken:
        return EXIT_BROKEN_PIPE
    if bad or stdout.error is not None:
        return EXIT_USAGE
    return EXIT_OK if fitted(record) else EXIT_UNCONVERGED


def _joint_record(group, args, started) -> dict:
    import equinox as eqx
    import numpy as np

    context = _fit_context(args)
    fs = context["fs"]
    first = _scene(fs, group[0], args.fov, args.falloff)
    scenes = [eqx.tree_at(lambda s: s.light, first,
                          _scene(fs, p, args.fov, args.falloff).light)
              for p in group]
    images = np.stack([p.loaded.linear for p in group])
    options = dict(response=_set_sampling(group, first, args, context),
                   exclude=np.stack([p.exclude for p in group]),
                   solver=context["solver"], max_steps=args.max_steps,
                   free_light=args.free == "light")
    if args.model != "auto":
        result = fs.fit_joint(images, scenes, context["model"], **options)
        return joint_record(group, result, args, time.perf_counter() - started)
    selection = fs.select_joint(images, scenes, **options)
    record = joint_record(group, selection.best, args, time.perf_counter() - started)
    record["model"] = selection.model
    record["selection"] = dict(
        criterion="bic", choice=selection.model,
        distinguishable=selection.distinguishable, reason=selection.reason,
        margin=json_float(selection.margin, 4),
        scores={k: json_float(v, 10) for k, v in selection.scores.items()},
        alphas={k: json_float(r.alpha) for k, r in selection.results.items()})
    return record


def batchable(args) -> bool:
    """Whether images of one size share a scene (sphere and light given, one
    model and set of free colours); with a light per image, all but the light."""
    return (args.sphere != "auto" and args.light != "auto"
            and "auto" not in (args.model, args.free))


def _prepare(path, light, args) -> PreparedImage:
    try:
        return prepare_image(path, args, light)
    except Failure:
        # Only a folder without images stays in the list; asked only on failure,
        # as a stat per image costs a small image a few percent of its time.
        if os.path.isdir(path):
            raise folder_failure(path) from None
        raise
    except Exception as exc:  # noqa: BLE001 - any surprise is this file's error
        raise Failure(path, f"cannot be read ({type(exc).__name__}: "
                      f"{exception_text(exc)})") from None


def _fit_all(run, paths) -> None:
    """Fit every image, chunk by chunk: a chunk is handed to the fitting thread,
    and while it runs the previous chunk's records are emitted and the next chunk
    is read."""
    together = batchable(run.args)
    chunk: list = []  # (path, PreparedImage or Failure), in input order
    images = nbytes = 0  # the chunk's prepared images and their bytes
    running = None  # the chunk whose fits were dispatched and not yet emitted
    lights = run.lights or itertools.repeat(None)
    with Prepared(zip(paths, lights),
                  lambda entry: _prepare(*entry, run.args)) as prepared:
        for path, item in prepared:
            chunk.append((path, item))
            if isinstance(item, PreparedImage):
                images, nbytes = images + 1, nbytes + item.nbytes
            if not together or images >= CHUNK_IMAGES or nbytes >= CHUNK_BYTES:
                dispatched = _dispatch(run, chunk, together)
                _finish(run, running)
                running = dispatched
                chunk, images, nbytes = [], 0, 0
                if run.finished:
                    return
        dispatched = _dispatch(run, chunk, together)
        _finish(run, running)
        _finish(run, dispatched)


class _Dispatched:
    """A chunk whose fits are running: per input, in order, a failure's message,
    or where its record is among the results of `fits` (one `_Fit` per scene)."""

    def __init__(self):
        # ("failure", message) or ("fit", scene key, index, notes)
        self.entries: list = []
        self.fits: dict = {}


def _dispatch(run, chunk, together) -> _Dispatched:
    """Start the fits of a chunk (JAX runs them while Python goes on)."""
    dispatched = _Dispatched()
    groups: dict = {}
    for _, item in chunk:
        if isinstance(item, Failure):
            dispatched.entries.append(("failure", str(item)))
            continue
        key = (item.loaded.shape if together and item.factor == 1
               else ("alone", len(groups)))
        groups.setdefault(key, []).append(item)
        dispatched.entries.append(("fit", key, len(groups[key]) - 1, item.notes))
    dispatched.fits = {key: _Fit(run, group) for key, group in groups.items()}
    return dispatched


def _finish(run, dispatched) -> None:
    """Emit a dispatched chunk's records and failures in input order."""
    if dispatched is None:
        return
    for entry in dispatched.entries:
        if run.finished:
            return
        if entry[0] == "failure":
            run.fail(entry[1])
        else:
            _, key, index, notes = entry
            outcome = dispatched.fits[key].outcome(index)
            for note in notes:
                run.note(note)
            if isinstance(outcome, str):
                run.fail(outcome)
            else:
                run.emit(*outcome)
        run.show_progress()


class _Fit:
    """The fits of a group of one scene, queued for the fitting thread;
    `outcome(k)` waits for them and is image `k`'s `(record, text)` or its
    failure's message."""

    def __init__(self, run, group):
        self.future = run.fitter.submit(_fit_group, run, group)

    def outcome(self, index):
        return wait_for(self.future)[index]


def _fit_group(run, group) -> list:
    """Each image's `(record, text)` or failure message, in order. A group that
    runs out of memory is fitted again image by image, so that only the images
    that do not fit are errors."""
    started = time.perf_counter()
    try:
        pending = _start(group, run.args, run.fit_context())
        records = _records(group, pending, run.args, started)
    except Exception as exc:  # noqa: BLE001 - sorted below
        # Any surprise is these images' error: the others are still fitted.
        if len(group) > 1:
            return [_fit_group(run, [prepared])[0] for prepared in group]
        problem = ("out of memory while fitting it" if _out_of_memory(exc)
                   else f"the fit failed ({exception_text(exc)})")
        return [f"{prepared.path}: {problem}" for prepared in group]
    return [(record, run.record_text(record)) for record in records]


def _out_of_memory(exc) -> bool:
    """A MemoryError, or XLA's failure to allocate (RESOURCE_EXHAUSTED)."""
    return isinstance(exc, MemoryError) or (
        isinstance(exc, RuntimeError) and "RESOURCE_EXHAUSTED" in str(exc)
    )


def _fit_context(args) -> dict:
    configure_jax(args.no_cache)
    _keep_responses(args.no_cache)
    import fitshade as fs

    from ..models import model_named
    from ..solvers import solver_named
    from .arguments import model_options

    specular = "grey" if args.free == "grey" else "rgb"
    return dict(
        fs=fs, solver=solver_named(args.solver),
        model=None if args.model == "auto" else model_named(args.model,
                                                            **model_options(args)),
        free=fs.Free(specular=specular, light=args.light == "auto"),
        sampling={},  # per scene: the pixel sampling found on its first chunk
    )


def _keep_responses(no_cache: bool) -> None:
    """Found pixel responses kept in the cache folder, unless it is off or cannot
    be used (`configure_jax` has then said so)."""
    folder = os.path.join(cache_base(), "responses")
    usable = not cache_disabled(no_cache) and unusable(folder) is None
    kept_responses.enable(folder if usable else None)


def _scene(fs, prepared, fov, falloff):
    height, width = prepared.loaded.shape
    light = (fs.Directional(prepared.light) if prepared.light_position is None
             else fs.Point(prepared.light_position, falloff=falloff))
    if fov is None:
        return fs.Scene(width, height, fs.Sphere(*prepared.fit_sphere), light=light)
    return fs.Scene(width, height, fs.SphereAt(prepared.centre), light=light,
                    camera=fs.Pinhole(fov))


def _start(group, args, context):
    """Dispatch the fits of one scene's images: a batched `FitResult` (on the
    device, maybe still running), or finished records (model selection)."""
    import numpy as np

    fs = context["fs"]
    scene = _scene(fs, group[0], args.fov, args.falloff)
    if "auto" in (args.model, args.free):
        return [_selected(prepared, scene, args, context) for prepared in group]
    options = dict(solver=context["solver"], free=context["free"],
                   max_steps=args.max_steps)
    if len(group) == 1 and group[0].factor > 1:
        from .reduce import fit_binned

        return fit_binned(group[0], scene, context["model"], blur=args.blur,
                          **options)
    if light_list.given(args):
        return _each_under_its_light(group, scene, args, context, options)
    if len(group) == 1:
        (prepared,) = group
        # A sphere found from the outline: its uncertainty enters the errors.
        found = (prepared.sphere_stderr if prepared.centre is None
                 and prepared.light_position is None else None)
        return fs.fit(prepared.loaded.linear, scene, context["model"],
                      exclude=prepared.exclude,
                      response=_response_of(prepared.loaded.linear, scene, args),
                      sphere_uncertainty=found, **options)
    images = np.stack([p.loaded.linear for p in group])
    # Every chunk of this size of image is padded to the most a chunk holds, so
    # that one compiled program serves them all (a short last chunk, or a second
    # run on fewer files, compiles nothing new).
    capacity = min(CHUNK_IMAGES, max(1, CHUNK_BYTES // group[0].nbytes))
    return fs.fit_batch(images, scene, context["model"],
                        exclude=np.stack([p.exclude for p in group]),
                        response=_scene_sampling(images, scene, group[0].fit_sphere,
                                                 args, context),
                        pad_to=capacity, **options)


def _each_under_its_light(group, scene, args, context, options):
    """The fits of images of one size, each under its own light (`--lights`,
    `--light-positions`): one `fit` each, all of them one compiled program
    (every pixel of the sphere is a row, whatever the light), with one pixel
    sampling for the set. A `FitResult` with a
    leading axis for more than one image."""
    import jax
    import numpy as np

    fs = context["fs"]
    response = _set_sampling(group, scene, args, context)
    results = [fs.fit(prepared.loaded.linear,
                      _scene(fs, prepared, args.fov, args.falloff),
                      context["model"], exclude=prepared.exclude, response=response,
                      **options) for prepared in group]
    if len(results) == 1:
        return results[0]
    return jax.tree_util.tree_map(
        lambda *leaves: np.stack([np.asarray(leaf) for leaf in leaves]), *results)


def _set_sampling(group, scene, args, context):
    """The pixel response of a set of images of one sphere under lights of their
    own: given, or with `--supersample auto` / `--blur auto` read from their outlines
    (the light does not move the outline), and kept for the set's later images
    once it is known."""
    import numpy as np

    key = (group[0].loaded.shape, group[0].fit_sphere)
    found = context["sampling"]
    if key in found:
        return found[key]
    response = _response_of(np.stack([p.loaded.linear for p in group]), scene, args,
                            batched=True)
    if response.known:
        found[key] = response
    return response


def _scene_sampling(images, scene, sphere, args, context):
    """`fit_batch`'s pixel response for a chunk of one scene's images: with
    `--supersample auto` or `--blur auto`, the response found on the scene's
    first chunk, once it is known (the outlines of a few images decide it, and
    reading them again for every chunk would cost more than their fits), else
    found again."""
    key = (images.shape[1:], sphere)
    found = context["sampling"]
    if key in found:
        return found[key]
    response = _response_of(images, scene, args, batched=True)
    if response.known:
        found[key] = response
    return response


def _response_of(images, scene, args, batched=False):
    """The pixel response of `--supersample` and `--blur`: each as given, or found
    from the outline of `images` (a stack, with `batched`) where it is auto; a
    found one is kept between runs (`kept_responses`)."""
    import fitshade as fs

    if args.supersample != "auto" and args.blur != "auto":
        return fs.PixelResponse(args.supersample, blur=float(args.blur))
    return kept_responses.found(
        images, scene, (args.supersample, args.blur, batched),
        lambda: _find_response(images, scene, args, batched))


def _find_response(images, scene, args, batched):
    import dataclasses

    import fitshade as fs

    from ..response import found_blur

    if args.supersample == "auto":
        response = fs.pixel_response(images, scene, batched=batched)
    else:
        blur, blur_stderr = found_blur(images, scene, batched=batched)
        response = fs.PixelResponse(args.supersample, blur=blur,
                                    blur_stderr=blur_stderr)
    if args.blur == "auto":
        return response
    return dataclasses.replace(response, blur=float(args.blur), blur_stderr=0.0)


def _records(group, pending, args, started) -> list[dict]:
    """One record per image of a group, in order, from `_start`'s result."""
    import jax
    import numpy as np

    if isinstance(pending, list):
        return pending
    # One transfer to the host per field; a single fit gains a batch axis.
    single = len(group) == 1
    host = jax.tree_util.tree_map(
        lambda leaf: np.asarray(leaf)[None] if single else np.asarray(leaf), pending)
    share = (time.perf_counter() - started) / len(group)
    records = fit_records(group, host, args,
                          [prepared.seconds + share for prepared in group])
    for prepared, record in zip(group, records):
        _note_binning(prepared, record)
        _note_mismatch(prepared, record)
        _note_intensity(prepared, record)
    return records


def _note_binning(prepared, record) -> dict:
    """Say so in the record when the fit ran on binned pixels (the sphere stays
    in the file's pixels)."""
    if prepared.factor > 1:
        from .reduce import describe_binning

        record.update(describe_binning(prepared, record))
    return record


def _note_intensity(prepared, record) -> dict:
    """The light intensity the image was divided by (`--light-intensities`)."""
    if prepared.intensity is not None:
        record["light_intensity"] = [float(v) for v in prepared.intensity]
    return record


def _note_mismatch(prepared, record) -> dict:
    """A given sphere that the image's outline contradicts: not converged, however
    the fit went (the light, fitted too, can absorb part of a wrong radius)."""
    if prepared.mismatch is not None:
        record["converged"] = False
        record["sphere_mismatch"] = prepared.mismatch
        record["reason"] = "sphere_mismatch"
    return record


def _selected(prepared, scene, args, context) -> dict:
    """`--model auto` / `--free auto`: score every candidate, fit the chosen one."""
    from ..selection import freedoms, select, to_json

    fs = context["fs"]
    # auto: the microfacet lobes (as Mitsuba's rough plastic) beside the classic
    # ones; the criterion keeps Phong or Blinn where they explain the image.
    models = ((fs.Phong(), fs.Blinn(), fs.GGX(), fs.Beckmann())
              if args.model == "auto" else (context["model"],))
    free = (freedoms(light=args.light == "auto") if args.free == "auto"
            else context["free"])
    # A binned image's sampling is given with whether it is exact.
    if prepared.factor != 1:
        from .reduce import binned_response

        response = binned_response(prepared, scene, args.blur)
    else:
        response = _response_of(prepared.loaded.linear, scene, args)
    started = time.perf_counter()
    # The record is the chosen candidate's own fit, `fit`'s answer, whose program
    # every classic candidate shares (and every microfacet one another).
    # A sphere found from the outline: its uncertainty enters the chosen fit's
    # errors, as a single fit's.
    found = (prepared.sphere_stderr if prepared.centre is None
             and prepared.light_position is None else None)
    selection = select(prepared.loaded.linear, scene, models=models, free=free,
                       exclude=prepared.exclude, solver=context["solver"],
                       max_steps=args.max_steps, response=response,
                       sphere_uncertainty=found)
    seconds = prepared.seconds + time.perf_counter() - started
    record = _note_intensity(prepared, _note_mismatch(prepared, _note_binning(
        prepared, fit_record(prepared, selection.fit, args, seconds))))
    best = selection.best
    record["model"] = best.name
    if best.name in MICROFACET_NAMES:
        record = microfacet_record(record)
    record["free"] = dict(specular=best.free.specular,
                          diffuse=best.free.diffuse, ambient=best.free.ambient)
    record["selection"] = to_json(selection)
    return record
