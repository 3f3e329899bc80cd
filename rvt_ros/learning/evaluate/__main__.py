"""`python -m rvt_ros.learning.evaluate`: `rvt-ros eval` without the ROS runner (no --ros)."""
import sys

from rvt_ros.learning.evaluate.cli import main

sys.exit(main())
