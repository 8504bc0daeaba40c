"""ROS 2 message definitions: jaxpalp's own (``jaxpalp_msgs``) and the standard ones used.

``jaxpalp_msgs`` is a ROS 2 interface package shipped with this module
(``hw/ros2/jaxpalp_msgs``: ``package.xml``, ``CMakeLists.txt``, ``msg/``, ``srv/``,
``action/``; a lab builds it with ``colcon build`` in its workspace); its ``.msg`` files are
the one definition, read from the package here. The standard types jaxpalp writes (as
ROS 2 Jazzy and Kilted define them) are below, in the ``.msg`` language without comments.

:func:`msgdef` assembles a type's full definition the way ``ros2 bag record`` stores it as
an MCAP schema (encoding ``ros2msg``): the type's own text, then, for each type it depends
on (depth first, each once), a line of 80 ``=``, ``MSG: pkg/Type`` and its text.
"""

from __future__ import annotations

import functools
import re
from importlib import resources

#: The package of jaxpalp's own messages.
PACKAGE = "jaxpalp_msgs"

_SEP = "=" * 80

#: The standard types used (and what they depend on), by "pkg/msg/Type".
STANDARD = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "builtin_interfaces/msg/Duration": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/msg/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/msg/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion "
                              "orientation\n",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    "geometry_msgs/msg/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
    "geometry_msgs/msg/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "visualization_msgs/msg/UVCoordinate": "float32 u\nfloat32 v\n",
    "visualization_msgs/msg/MeshFile": "string filename\nuint8[] data\n",
    "visualization_msgs/msg/Marker": (
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n"
        "int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n"
        "int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n"
        "int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
        "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
        "std_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage "
        "texture\nvisualization_msgs/UVCoordinate[] uv_coordinates\nstring text\n"
        "string mesh_resource\nvisualization_msgs/MeshFile mesh_file\n"
        "bool mesh_use_embedded_materials\n"),
    "visualization_msgs/msg/MarkerArray": "visualization_msgs/Marker[] markers\n",
}

_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
               "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}


def interface_dir():
    """The ``jaxpalp_msgs`` package directory (a ``importlib.resources`` Traversable)."""
    return resources.files("hw.ros2").joinpath(PACKAGE)


def _full(name: str) -> str:
    """"pkg/Type" or "pkg/msg/Type" -> "pkg/msg/Type"."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return name
    raise ValueError(f"type: expected 'pkg/Type' or 'pkg/msg/Type', got {name!r}")


@functools.cache
def definition(name: str) -> str:
    """The ``.msg`` text of one message type ("pkg/msg/Type" or "pkg/Type").

    Raises:
        ValueError: not a jaxpalp_msgs message nor one of :data:`STANDARD`.
    """
    full = _full(name)
    if full in STANDARD:
        return STANDARD[full]
    pkg, _, typ = full.split("/")
    f = interface_dir().joinpath("msg", f"{typ}.msg")
    if pkg != PACKAGE or not f.is_file():
        raise ValueError(f"type: expected a {PACKAGE} message or one of "
                         f"{sorted(STANDARD)}, got {name!r}")
    return f.read_text()


def dependencies(text: str) -> list[str]:
    """The non-primitive field types of a ``.msg`` text ("pkg/msg/Type"), in order."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ, rest = line.split(None, 1)
        if "=" in rest.split(None, 1)[0]:
            continue  # a constant
        base = re.sub(r"\[[^\]]*\]$", "", typ)  # arrays: T[], T[N], T[<=N]
        base = re.sub(r"<=\d+$", "", base)  # bounded strings
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        if "/" not in base:
            raise ValueError(f"field type {typ!r}: expected a package-qualified name")
        out.append(_full(base))
    return out


@functools.cache
def msgdef(name: str) -> str:
    """The full definition of a type as an MCAP ``ros2msg`` schema (see the module)."""
    full = _full(name)
    text = definition(full)
    seen, order = {full}, []

    def visit(t: str) -> None:
        for dep in dependencies(definition(t)):
            if dep not in seen:
                seen.add(dep)
                order.append(dep)
                visit(dep)

    visit(full)
    parts = [text.rstrip("\n")]
    for dep in order:
        pkg, _, typ = dep.split("/")
        parts += [_SEP, f"MSG: {pkg}/{typ}", definition(dep).rstrip("\n")]
    return "\n".join(parts) + "\n"


def message_types() -> list[str]:
    """The jaxpalp_msgs message types shipped ("jaxpalp_msgs/msg/Type")."""
    d = interface_dir().joinpath("msg")
    return sorted(f"{PACKAGE}/msg/{f.name[:-4]}" for f in d.iterdir() if f.name.endswith(".msg"))
