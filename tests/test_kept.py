"""The identity-keyed cache the engine's metrics and the stop search's standing places share."""

from natproj_core.common.kept import KeptByIdentity


def test_a_value_is_built_once_per_key_and_the_least_recently_used_goes_first():
    built = []
    cache = KeptByIdentity(2)

    def get(key):
        return cache.get(key, None, lambda: built.append(key) or f"v{key}")

    assert [get(1), get(1), get(2), get(1), get(3)] == ["v1", "v1", "v2", "v1", "v3"]
    assert built == [1, 2, 3]
    get(1)  # still kept: used after 2
    get(2)  # dropped when 3 came in: built again
    assert built == [1, 2, 3, 2]


def test_an_entry_keeps_what_its_key_names_by_id():
    cache = KeptByIdentity(4)
    hulls = (object(), object())
    key = tuple(map(id, hulls))
    cache.get(key, hulls, lambda: "place")
    assert cache._entries[key][1] is hulls
