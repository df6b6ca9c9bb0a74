"""Map stores (``hdmap.ports.MapStore``): in memory now; SQLite and PostGIS adapters."""
