"""Shared benchmark helpers."""


def clear_caches():
    """Empty every cache of the package (array caches, lru caches, ESKF gain schedules)."""
    from navtrade.experiments import montecarlo
    from navtrade.fusion import eskf, linear, models
    from navtrade.sensors import noise

    for cache in (montecarlo._INS_CACHE, models._STAGE1, noise._DRAWS, eskf._SCHEDULES):
        cache.clear()
    montecarlo._truth_cached.cache_clear()
    linear.gain_sequence.cache_clear()
