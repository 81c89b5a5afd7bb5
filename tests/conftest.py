"""Test session set-up: quiet Warp, no backward kernels (compile time), one torch thread (2-core CI)."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402
import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING
wp.config.enable_backward = False
torch.set_num_threads(1)   # tiny tensors: more threads only add OpenMP hand-offs (20x slower convs on 2 vCPUs)
