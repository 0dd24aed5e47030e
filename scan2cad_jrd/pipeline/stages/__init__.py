"""Stage adapters: each module wraps library functions as pipeline stages and registers them
(``register_stages(registry)``); :func:`scan2cad_jrd.pipeline.registry.default_registry` collects them."""
