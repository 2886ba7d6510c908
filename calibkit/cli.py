"""calibkit: fisheye calibration with Scaramuzza's OCam model, and what consumes it.

  calibkit detect SESSION                 find the checkerboard corners (cached)
  calibkit calibrate SESSION [-o MODEL]   calibrate the OCam model, print the error table
  calibkit crosscheck SESSION             fit OpenCV's and mrcal's models to the same corners, compare
  calibkit calibrate VIDEO.mp4 [--every 0.25s]   calibrate from the sharp, novel frames of a video
  calibkit calibrate S1 S2 ... -o models/        several sessions, one model each (a batch)
  calibkit report SESSION|MODEL --out D   an HTML report with plots
  calibkit capture-plan SESSION|MODEL     the least constrained image regions, where to put the board next
  calibkit export MODEL --to T -o FILE    to calibkit, ocamcalib, mrcal or opencv-fisheye
  calibkit undistort IMAGE --model M      reproject a fisheye image (perspective, cylindrical, ...)
  calibkit pattern --board 9x7 --square 30mm -o F.pdf   a printable checkerboard, ChArUco or AprilGrid
  calibkit laser IMAGE --model M          ceiling height from the laser dot
  calibkit ceiling IMAGE --model M --height H   ceiling corners, room size, camera in the room
  calibkit info MODEL                     print a model file (calibkit JSON or calib_results.txt)
  calibkit synth session OUT              render a synthetic checkerboard session with ground truth
  calibkit synth room OUT                 render rooms seen by an upward fisheye, with ground truth
  calibkit synth sequence OUT             render a SLAM sequence (odometry, photos, truth)
  calibkit slam experiment                the 2017 thesis's EKF/UKF SLAM experiment, simulated, Monte Carlo
  calibkit slam run SEQUENCE --model M    laser + ceiling + SLAM over an image sequence
  calibkit demo [--out reports/demo]      everything end to end from a rendered lens, one HTML page

The batch commands (laser, ceiling, undistort, calibrate S1 S2 ...) take --scheduler local or
--scheduler tcp://HOST:PORT to run on a Dask cluster (pip install calibkit[dask]).

Every command that writes does so atomically; bad input gives one line on
stderr and exit status 2. `calibkit COMMAND --help` for the options.
"""

import argparse
import importlib
import os
import signal
import sys
import threading

# One BLAS thread per call, set before numpy loads: calibkit's products are small (a
# Jacobian block, an edge fit), where OpenBLAS's threads cost more than they give
# (measured: the ceiling stage's CPU time per 1280x720 image 189 -> 117 ms), and the
# batch commands already use the cores with their own workers. Set it to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .commands import FAMILIES  # noqa: E402


class _Terminated(BaseException):
    """Raised by the SIGTERM handler; BaseException so that no `except Exception` swallows it."""


def _terminated(signum, frame):
    # once terminating, a second SIGTERM must not interrupt the unwinding (the cleanup of the
    # half-written outputs); SIGKILL still ends the process
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise _Terminated()


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every other bad input (`calibkit COMMAND --help`
    shows the usage); its subcommands' parsers are of this class too."""

    def error(self, message):
        sys.stderr.write(f"calibkit: error: {self.prog[len('calibkit '):] or 'calibkit'}: {message} "
                         f"(see {self.prog} --help)\n")
        sys.exit(2)


def _parser():
    p = _Parser(prog="calibkit", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in FAMILIES:
        importlib.import_module(f"calibkit.commands.{name}").register(sub)
    return p


def _stdout_closed():
    """The reader of stdout went away (`calibkit info M | head -1`): stop quietly, as a tool
    killed by SIGPIPE does, and point stdout at /dev/null so that the interpreter's last flush
    does not complain."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no real stdout (a test's capture): nothing to point
        pass
    return 128 + signal.SIGPIPE


def main(argv=None):
    a = _parser().parse_args(argv)
    from .commands.common import check_numbers, eprint, set_argv
    set_argv(argv)
    from .errors import CalibkitError
    # SIGTERM unwinds like Ctrl-C, so that every half-written output is removed on the way out
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminated) if main_thread else None
    command = " ".join(str(v) for v in (a.command, getattr(a, "what", None)) if v)
    try:
        try:
            check_numbers(a, command)
            code = a.run(a)
            sys.stdout.flush()  # here, where a closed pipe is caught, not at the interpreter's exit
            return code
        except CalibkitError as e:
            eprint(f"calibkit: error: {e}")
            return 2
        except BrokenPipeError:
            return _stdout_closed()
        except (KeyboardInterrupt, _Terminated):
            raise
        except Exception as e:  # a bug, not bad input: still one line unless asked
            if os.environ.get("CALIBKIT_DEBUG"):
                raise
            eprint(f"calibkit: internal error: {e.__class__.__name__}: {e} (CALIBKIT_DEBUG=1 shows the traceback)")
            return 3
    # outside the handlers above, so that a signal arriving while one of them runs (an error
    # being printed, a file being removed) still ends here and not in a traceback
    except KeyboardInterrupt:
        eprint("calibkit: interrupted")
        return 130
    except _Terminated:
        eprint("calibkit: terminated")
        return 143
    except BrokenPipeError:  # stdout's reader gone while an error was printed to stderr's pipe
        return _stdout_closed()
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
