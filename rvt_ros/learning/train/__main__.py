"""`python -m rvt_ros.learning.train` (torchrun runs it so): `rvt-ros train`."""
import sys

from rvt_ros.learning.train.cli import main

sys.exit(main())
