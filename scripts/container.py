#!/usr/bin/env python3
"""Thin wrapper: same as the `msv-container` entry point (see msv_ros/container.py)."""

import sys

from msv_ros.container import main

if __name__ == "__main__":
    sys.exit(main())
