"""The ``pyvox`` command line: ``pyvox devices | demo | render``."""
import argparse
import json
import sys

from . import __version__


def _cmd_devices(args):
    from .cl import devices
    from .errors import DeviceError
    try:
        devs = devices()
    except DeviceError as exc:
        print("pyvox: %s" % exc, file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(devs, indent=2))
        return 0
    if not devs:
        print("no OpenCL device found")
        return 1
    print("%-3s %-40s %-28s %-5s %4s %10s %10s  %s" % ("#", "device", "platform", "type", "CU",
                                                       "mem MiB", "alloc MiB", "OpenCL"))
    for d in devs:
        print("%-3d %-40s %-28s %-5s %4d %10d %10d  %s" % (
            d["index"], d["name"][:40], d["platform"][:28], d["type"], d["compute_units"],
            d["global_mem_bytes"] >> 20, d["max_alloc_bytes"] >> 20, d["opencl_version"]))
    return 0


def _cmd_demo(args):
    from .demo import run_demo
    return run_demo(out=args.out, samples=args.samples, device=args.device)


def _float_or_triple(text, name):
    parts = [float(x) for x in text.split(",")]
    if len(parts) not in (1, 3):
        raise ValueError("%s must be a number or r,g,b, got %r" % (name, text))
    return parts[0] if len(parts) == 1 else parts


def _cmd_render(args):
    import os
    from .image import write_image
    from .render import Camera, render
    from .volume import load
    try:
        vol = load(args.input)
        env = args.env if os.path.exists(args.env) else _float_or_triple(args.env, "--env")
        lod = args.lod if args.lod == "auto" else int(args.lod)
        cam = Camera.frame(vol, direction=_float_or_triple(args.direction, "--direction"), fov=args.fov,
                           width=args.width, height=args.height)
        img = render(vol, cam, spp=args.spp, lod=lod, phase=args.phase,
                     albedo=_float_or_triple(args.albedo, "--albedo"), env=env, density_scale=args.density_scale,
                     density_mode=args.density_mode, max_depth=args.max_depth, seed=args.seed,
                     threads=args.threads, progress=not args.quiet)
        write_image(args.output, img)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print("pyvox render: %s" % exc, file=sys.stderr)
        return 2
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="pyvox", description=__doc__)
    p.add_argument("--version", action="version", version="pyvox " + __version__)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    d = sub.add_parser("devices", help="list the OpenCL devices pyvox can use")
    d.add_argument("--json", action="store_true", help="print JSON")
    d.set_defaults(func=_cmd_devices)
    m = sub.add_parser("demo", help="run the built-in end-to-end job and write its outputs")
    m.add_argument("--out", default="pyvox_demo", help="output folder (default: pyvox_demo)")
    m.add_argument("--samples", type=int, default=1 << 20, help="SGGX samples per lobe")
    m.add_argument("--device", default=None, help="device index or name (default: PYVOX_DEVICE, a GPU, else CPU)")
    m.set_defaults(func=_cmd_demo)
    r = sub.add_parser("render", help="path-trace a volume or pyramid (.npz) to an image (EXR, PNG)")
    r.add_argument("input", help="volume or pyramid file written by pyvox (.npz)")
    r.add_argument("-o", "--output", required=True, help="image file (.exr keeps linear float RGBA)")
    r.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    r.add_argument("--lod", default="auto", help="'auto' (footprint rule) or a level index (default auto)")
    r.add_argument("--width", type=int, default=256)
    r.add_argument("--height", type=int, default=256)
    r.add_argument("--fov", type=float, default=40.0, help="vertical field of view, degrees")
    r.add_argument("--direction", default="0.4,0.5,1", help="camera direction from the centre, x,y,z")
    r.add_argument("--phase", default="specular", help="specular, diffuse, fiber or isotropic")
    r.add_argument("--albedo", default="0.9", help="number or r,g,b")
    r.add_argument("--env", default="1.0", help="constant radiance, r,g,b, or a lat-long image path")
    r.add_argument("--density-scale", type=float, default=1.0)
    r.add_argument("--density-mode", default="directional", help="directional or isotropic")
    r.add_argument("--max-depth", type=int, default=64)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--threads", type=int, default=None, help="default: all available cores")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)
    return p


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return args.func(args)
