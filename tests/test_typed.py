import pytest

from vgmr.typed import typed


@pytest.mark.parametrize("value, kind, expected", [
    ("no", bool, False), ("YES", bool, True), (1, bool, True), (" 12 ", int, 12), (3, float, 3.0),
    ("2.5e-3", float, 0.0025), ("[8, 16]", list[int], [8, 16]), ("8,16", list[int], [8, 16]), ((4,), list[int], [4]),
    ("1e3", str, "1e3"),
])
def test_values_convert_to_their_declared_type(value, kind, expected):
    assert typed("x", value, kind) == expected and type(typed("x", value, kind)) is type(expected)


@pytest.mark.parametrize("value, kind, allowed", [
    (2, bool, "a boolean"), ("1.5", int, "an integer"), (True, int, "an integer"), ("inf", float, "a finite number"),
    (None, float, "a finite number"), (5, str, "text"), ("8,x", list[int], "a list of ints"),
])
def test_a_value_that_does_not_fit_names_the_field_the_value_and_the_type(value, kind, allowed):
    with pytest.raises(ValueError, match=rf"^x={value!r}; allowed: {allowed}".replace("(", r"\(").replace(")", r"\)")):
        typed("x", value, kind)
