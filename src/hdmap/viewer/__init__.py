"""The map viewer: a Leaflet page of the HD map, its changes and the sessions' trajectories.

``render_standalone(objects_fc, changes_fc, sessions_fc, title=...)`` gives one offline HTML
file; the API serves the same page at ``/viewer`` (``hdmap.api.routes.viewer``). See
docs/viewer.md.
"""

from hdmap.viewer.render import LEAFLET_VERSION, render_served, render_standalone, static_dir

__all__ = ["LEAFLET_VERSION", "render_served", "render_standalone", "static_dir"]
