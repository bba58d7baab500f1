"""The iBUG 68-point markup: groups, face parts, and the numbers people use for points."""

from aamcore.markup import IBUG68


def test_points_are_numbered_from_one_as_the_ibug_figure_numbers_them():
    # 0-based in arrays, 1-68 for people: the outer corner of the right eye is iBUG's 37.
    assert [IBUG68.number(i) for i in (0, 36, 67)] == [1, 37, 68]
    assert IBUG68.label(36) == "37 right_eye 1 (upper)"
    assert IBUG68.label(48) == "49 outer_lips 1 (lower)"
    assert IBUG68.label(67) == "68 inner_lips 8 (lower)"
    # each name's count within its group agrees with the number's place in the group
    assert {IBUG68.point_names[i].split()[0] for i in range(17)} == {"jaw"}
    assert IBUG68.point_names[16] == "jaw 17"
