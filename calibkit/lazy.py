"""Packages whose public names are imported on first use, so that importing the package
stays cheap (calibkit.laser, calibkit.ceiling)."""


def lazy_api(package: str, api: dict):
    """(__all__, __getattr__) for `package` from api {module: (names, ...)}: assign both at the
    package's top (PEP 562); a name is imported from its module when first asked for."""
    where = {name: mod for mod, names in api.items() for name in names}

    def __getattr__(name):
        if name in where:
            import importlib
            return getattr(importlib.import_module(where[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return sorted(where), __getattr__
