"""crtk_msgs classes generated at run time with genpy from the message text.

crtk_msgs is not packaged in Debian; the definitions below are those of the CRTK message package
(comments left out: they do not enter the md5). genpy computes the md5 from the text exactly as a
catkin build does, so these classes interoperate with a real dVRK: OperatingState must have md5
``b1bd4021639d9d9c5fbfff78d6ff3158`` and StringStamped ``5e3e46086181199270f1ac3a28a5977f``.
"""

from __future__ import annotations

from functools import cache

OPERATING_STATE = """\
Header header
string state
bool is_homed
bool is_busy
"""

STRING_STAMPED = """\
Header header
string string
"""

DEFINITIONS = {"crtk_msgs/OperatingState": OPERATING_STATE, "crtk_msgs/StringStamped": STRING_STAMPED}
EXPECTED_MD5 = {"crtk_msgs/OperatingState": "b1bd4021639d9d9c5fbfff78d6ff3158", "crtk_msgs/StringStamped": "5e3e46086181199270f1ac3a28a5977f"}


@cache
def message_class(type_name: str):
    """The generated class of ``crtk_msgs/OperatingState`` or ``crtk_msgs/StringStamped``."""
    import genpy.dynamic
    import std_msgs.msg

    text = DEFINITIONS[type_name]
    full = text + "=" * 80 + "\nMSG: std_msgs/Header\n" + std_msgs.msg.Header._full_text
    cls = genpy.dynamic.generate_dynamic(type_name, full)[type_name]
    if cls._md5sum != EXPECTED_MD5[type_name]:  # a changed definition would not talk to the robot
        raise RuntimeError(f"generated {type_name} has md5 {cls._md5sum}, expected {EXPECTED_MD5[type_name]}")
    return cls


def OperatingState():  # reads like the message class
    return message_class("crtk_msgs/OperatingState")


def StringStamped():
    return message_class("crtk_msgs/StringStamped")
