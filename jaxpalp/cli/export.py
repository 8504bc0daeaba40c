"""``jaxpalp export``: a run log to the robotics ecosystem's containers.

::

    jaxpalp export LOGDIR --mcap OUT.mcap [--encoding json|ros2] [--force-block N]

Writes the log's header, records and the raw streams (force, position, tactile) of every
recording it names to MCAP (:func:`hw.export_mcap.export_mcap`; topics ``/jaxpalp/...``,
JSON messages with JSON schemas; a survey's P(nodule) map after each sweep on
``/jaxpalp/survey_map``, replayed through ``jaxpalp.cli.survey.surveyor_of_header``), which
Foxglove and ROS 2 tools open next to a lab's other robot data. Needs the ``mcap`` extra.
``--encoding ros2`` writes ROS 2 messages in CDR instead
(:func:`hw.ros2.export.export_ros2_mcap`: standard types where one fits, ``jaxpalp_msgs``
for the rest), which ``ros2 bag`` and rosbags read; it needs the ``ros2`` extra. Exit 2
for a directory that is not a run log, another schema version, a corrupt log or a
recording that fails its check.
"""

from __future__ import annotations

HELP = "write a run log (records and raw streams) to MCAP"


def add_arguments(p) -> None:
    """The ``export`` options."""
    p.add_argument("log", metavar="LOGDIR", help="run log directory")
    p.add_argument("--mcap", required=True, metavar="OUT.mcap", help="the MCAP file to write")
    p.add_argument("--encoding", choices=("json", "ros2"), default="json",
                   help="json (default): JSON messages with JSON schemas; ros2: ROS 2 "
                        "messages in CDR (geometry_msgs, visualization_msgs, jaxpalp_msgs) "
                        "as ros2 bag writes them")
    p.add_argument("--force-block", type=int, default=1, metavar="N",
                   help="json: force samples per /jaxpalp/force message (default 1: one per "
                        "sample, plottable as is; e.g. 100 for a ten times smaller file)")


def run(args) -> int:
    """Export; prints the messages per topic (exit 0)."""
    if args.encoding == "ros2":
        if args.force_block != 1:
            raise ValueError("--force-block: expected 1 with --encoding ros2 (one "
                             "WrenchStamped per force sample)")
        from hw.ros2.export import export_ros2_mcap

        counts = export_ros2_mcap(args.log, args.mcap)
    else:
        from hw.export_mcap import export_mcap

        from .survey import surveyor_of_header

        counts = export_mcap(args.log, args.mcap, force_block=args.force_block,
                             make_surveyor=surveyor_of_header)
    total = sum(counts.values())
    print(f"jaxpalp export: {args.mcap}: {total} messages ("
          + ", ".join(f"{t} {n}" for t, n in counts.items()) + ")")
    return 0
