"""The routes, one module per resource: predict, health (probes and metrics), model, KServe v2.

Each module's endpoints are plain module-level functions that get the app's state through `service.deps`;
its `add_routes(router, auth)` adds them to the app's router with the contract the server's configuration
implies (`service.deps.RouteAuth`: the API key and the responses it adds).
"""
