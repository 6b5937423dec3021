"""`keypose analyze DATASET --demo 0 --task square -o workflow.json`: the VLM step on one demo."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import KeyposeError


def register(subparsers) -> None:
    from ..vlm.client import BASE_URL_ENV, DEFAULT_API_KEY_ENV, DEFAULT_MODEL, MODEL_ENV
    from ..vlm.frames import IMAGE_SOURCES

    p = subparsers.add_parser(
        "analyze",
        help="ask a vision-language model what happens in one demo (writes a workflow)",
        description="Sample frames of one demo, number them, ask an OpenAI-compatible "
        "vision-language model for the task's subtasks and contact events, check the "
        "answer strictly and write the workflow file (frames converted to trajectory "
        "frames). Apply it to every demo with `keypose label --workflow FILE`. "
        "Answers are cached on disk. See docs/vlm.md.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("dataset", help="robomimic HDF5 file or LeRobot dataset folder")
    p.add_argument("--demo", default="0", help="demo (or episode) number or name to analyse")
    p.add_argument("--task", default=None, help="task whose shipped context to use (can, square); or give --context")
    p.add_argument(
        "--context",
        default=None,
        metavar="FILE",
        help="task context JSON (description, objects, surfaces; docs/vlm.md)",
    )
    p.add_argument("-o", "--output", default=None, help="workflow JSON to write (required unless --print-prompt)")
    p.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    server = p.add_argument_group("server")
    server.add_argument(
        "--base-url",
        default=None,
        help=f"OpenAI-compatible base URL, e.g. http://localhost:8000/v1 (default: ${BASE_URL_ENV})",
    )
    server.add_argument("--model", default=None, help=f"model name (default: ${MODEL_ENV}, else {DEFAULT_MODEL})")
    server.add_argument(
        "--api-key-env",
        default=DEFAULT_API_KEY_ENV,
        metavar="NAME",
        help="environment variable holding the API key (never a file)",
    )
    server.add_argument("--timeout", type=float, default=120.0, help="seconds per attempt")
    server.add_argument(
        "--retries", type=int, default=4, help="further attempts after HTTP 429/5xx, timeouts, refused connections"
    )
    server.add_argument("--max-tokens", type=int, default=4096)
    server.add_argument("--temperature", type=float, default=0.0)
    server.add_argument("--repair", type=int, default=1, help="times an unusable answer is sent back with the reason")
    server.add_argument(
        "--cache-dir", default=None, help="answer cache (default: $KEYPOSE_CACHE_DIR/vlm or ~/.cache/keypose/vlm)"
    )
    server.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    frames = p.add_argument_group("frames")
    rate = frames.add_mutually_exclusive_group()
    rate.add_argument(
        "--fps",
        type=float,
        default=5.0,
        help="sampling rate in frames per second (of a 20 Hz robomimic demo, or of the LeRobot dataset's rate)",
    )
    rate.add_argument("--num-frames", type=int, default=None, help="sample this many frames instead")
    frames.add_argument(
        "--images", default="auto", choices=IMAGE_SOURCES, help="where the images come from (docs/vlm.md)"
    )
    frames.add_argument("--image-key", default=None, help="dataset image key under obs/ (e.g. agentview_image)")
    frames.add_argument(
        "--frames",
        dest="frames_dir",
        default=None,
        metavar="DIR",
        help="a folder written by `keypose render` to send instead",
    )
    frames.add_argument("--camera", default="agentview", help="camera to re-render with")
    frames.add_argument("--size", type=int, default=384, help="image side in pixels")
    frames.add_argument(
        "--save-frames", default=None, metavar="DIR", help="also write the numbered images sent to the model here"
    )
    p.add_argument(
        "--print-prompt",
        action="store_true",
        help="print the prompt and the sampled frames, ask nothing, write nothing",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..vlm import (
        ChatClient,
        ResponseCache,
        analyze_demo,
        demo_images,
        prompt_text,
        resolve_demo_name,
        write_workflow,
    )
    from ..vlm.analyze import _context

    if args.print_prompt:
        context = _context(args.task, args.context)
        name = resolve_demo_name(args.dataset, args.demo)
        shown = demo_images(
            args.dataset,
            name,
            fps=None if args.num_frames else args.fps,
            count=args.num_frames,
            source=args.images,
            image_key=args.image_key,
            frames_dir=args.frames_dir,
            camera=args.camera,
            size=args.size,
            progress=not args.quiet,
        )
        _save(shown, args.save_frames)
        print(prompt_text(context, shown.sampled, shown.source_fps))
        print(
            f"\n[{len(shown.sampled.frames)} images of {name} from {shown.source}, trajectory "
            f"frames {list(shown.sampled.frames)}]"
        )
        return 0
    if not args.output:
        raise KeyposeError("give -o FILE for the workflow (or --print-prompt)")
    output = Path(args.output)
    if output.exists() and not args.force:
        raise KeyposeError(f"{output} exists; pass --force to replace it")
    cache = None if args.no_cache else ResponseCache(args.cache_dir)
    client = ChatClient(
        args.base_url,
        args.model,
        api_key_env=args.api_key_env,
        timeout=args.timeout,
        retries=args.retries,
        max_tokens=args.max_tokens,
        temperature=args.temperature,
        cache=cache,
        verbose=not args.quiet,
    )
    if not args.quiet:
        print(f"asking {client.model} at {client.url} ...", file=sys.stderr)
    analysis = analyze_demo(
        args.dataset,
        args.demo,
        task=args.task,
        context=args.context,
        client=client,
        fps=None if args.num_frames else args.fps,
        count=args.num_frames,
        images=args.images,
        image_key=args.image_key,
        frames_dir=args.frames_dir,
        camera=args.camera,
        size=args.size,
        repair=args.repair,
        use_cache=not args.no_cache,
        progress=not args.quiet,
    )
    _save(analysis.images, args.save_frames)
    write_workflow(analysis.document, output)
    print(analysis.summary())
    task = analysis.document["meta"].get("task") or "TASK"
    print(
        f"wrote {output}; label every demo with:\n"
        f"  keypose label {args.dataset} --task {task} --workflow {output} -o labels.hdf5"
    )
    return 0


def _save(shown, folder) -> None:
    if not folder:
        return
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for k, (image, t) in enumerate(zip(shown.images, shown.sampled.frames)):
        image.save(folder / f"image_{k:03d}_frame_{t:05d}.png")
