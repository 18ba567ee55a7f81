"""The application: the ``simify`` command, the search configs per task and the pipeline.

The top layer of the project (see ``docs/design.md``): it may import every package below it
(:mod:`simify_scene`, :mod:`simify_gym`, :mod:`optim`, :mod:`real2sim`, :mod:`robot`), and none of
them imports it.
"""

import warnings

# SAPIEN warns on import when the system has no libvulkan and falls back to its own copy. No
# simify command renders with Vulkan (envs and drivers run with render_backend="none", pictures
# are ray-cast with open3d or drawn by matplotlib), so the warning only alarms users.
warnings.filterwarnings("ignore", message="Failed to find system libvulkan", category=UserWarning)
