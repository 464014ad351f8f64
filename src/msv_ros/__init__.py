"""ROS 2 glue of the project (conversions, QoS, the node machinery, DDS settings).

Importing it applies :func:`msv_ros.dds.apply`: DDS of every project process listens on loopback and shared
memory only unless ``MSV_DDS_NETWORK=1`` (see :mod:`msv_ros.dds`).
"""

from msv_ros import dds as _dds

_dds.apply()
