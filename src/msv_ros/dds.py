"""Where DDS listens: on loopback and shared memory only, unless the graph is opened to a network.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` limits whom a participant discovers, not where it listens: with it
rmw_fastrtps (Jazzy) adds its own UDPv4 transport without an interface allowlist, and every process has UDP
sockets on ``0.0.0.0`` and on the machine's external address. So every process of the project runs with the
Fast DDS profile :data:`PROFILE_XML` (Fast DDS 2.14, ``FASTRTPS_DEFAULT_PROFILES_FILE`` and, for Fast DDS 3,
``FASTDDS_DEFAULT_PROFILES_FILE``): transports SHM and UDPv4 with the interface allowlist ``127.0.0.1`` (no
built-in transports), discovery by unicast to ``127.0.0.1`` (initial peers, up to 64 participants per domain)
and no multicast locators; and ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` (where it was ``LOCALHOST`` or
unset), so that rmw_fastrtps uses the profile as it is. Such processes discover, and are discovered by,
ordinary ``LOCALHOST`` participants of the same host (``ros2`` CLI tools).

**The one switch** for a multi-host run: ``MSV_DDS_NETWORK=1`` (``msv-launch --network``) leaves DDS as the
environment configures it, with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` where it was ``LOCALHOST`` or unset.
A profile file of your own (``FASTRTPS_DEFAULT_PROFILES_FILE`` already set) is always kept.

:func:`apply` sets this in ``os.environ`` (``import msv_ros`` does it, before any rclpy context exists);
:func:`environment` gives a child process's environment. ``python -m msv_ros.dds`` prints the ``export`` lines
(``scripts/dev.sh`` evaluates them).
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Mapping, MutableMapping
from pathlib import Path

NETWORK_ENV = "MSV_DDS_NETWORK"  #: "1": open the graph to the network (no loopback profile)
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"

PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- msv-gnc: DDS on this host only (msv_ros.dds). SHM + UDPv4 on 127.0.0.1, unicast discovery on 127.0.0.1. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>msv_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>msv_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>64</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="msv_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>msv_shm</transport_id>
          <transport_id>msv_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def network_enabled(env: Mapping[str, str] | None = None) -> bool:
    """Whether ``MSV_DDS_NETWORK`` opens the graph to the network."""
    return (os.environ if env is None else env).get(NETWORK_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def profile_path() -> Path:
    """The loopback profile as a file (written once per user into the temporary directory, replaced atomically
    when its text differs, so that concurrent processes never read half a file)."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    d = Path(tempfile.gettempdir()) / f"msv_gnc-{uid}"
    path = d / "fastdds_loopback.xml"
    try:
        if path.read_text() == PROFILE_XML:
            return path
    except OSError:
        pass
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".fastdds_loopback.{os.getpid()}.xml"
    tmp.write_text(PROFILE_XML)
    os.replace(tmp, path)
    return path


def environment(base: Mapping[str, str] | None = None, network: bool | None = None) -> dict[str, str]:
    """``base`` (default ``os.environ``) with the DDS settings of the module docstring applied."""
    env = dict(os.environ if base is None else base)
    apply(env, network)
    return env


def apply(env: MutableMapping[str, str] | None = None, network: bool | None = None) -> None:
    """Apply the DDS settings to ``env`` (default ``os.environ``); ``network`` overrides ``MSV_DDS_NETWORK``."""
    env = os.environ if env is None else env
    if network is None:
        network = network_enabled(env)
    else:
        env[NETWORK_ENV] = "1" if network else "0"
    own_profile = any(env.get(v) and env.get(v) != str(_known_path()) for v in PROFILE_VARS)
    if network:
        for v in PROFILE_VARS:
            if env.get(v) == str(_known_path()):
                del env[v]
        if env.get(RANGE_VAR, "") in ("", "LOCALHOST", "SYSTEM_DEFAULT") and not own_profile:
            env[RANGE_VAR] = "SUBNET"
        return
    if own_profile:
        return
    path = str(profile_path())
    for v in PROFILE_VARS:
        env[v] = path
    if env.get(RANGE_VAR, "") in ("", "LOCALHOST"):
        env[RANGE_VAR] = "SYSTEM_DEFAULT"


def _known_path() -> Path:
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"msv_gnc-{uid}" / "fastdds_loopback.xml"


def main(argv: list[str] | None = None) -> int:
    """Print ``export`` lines of the settings (for ``eval "$(python -m msv_ros.dds)"``)."""
    env = environment()
    for var in (*PROFILE_VARS, RANGE_VAR, NETWORK_ENV):
        if var in env:
            print(f"export {var}={env[var]}")
        else:
            print(f"unset {var}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
