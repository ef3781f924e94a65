"""The generated example shapes (binpick.shapes): the symmetric prisms of issue 20."""

import numpy as np
import pytest

from binpick.errors import PartError
from binpick.parts import get_part
from binpick.shapes import PRISM_SHAPES, example_mesh, write_example


@pytest.mark.parametrize(("name", "order", "axis_up"), [("pentprism", 10, True), ("hexbar", 12, False),
                                                         ("tribar", 6, False)])
def test_prisms_have_their_symmetry_and_rest_as_described(name, order, axis_up, tmp_path):
    m = example_mesh(name)
    assert m.is_watertight and np.allclose(m.center_mass, 0.0, atol=1e-9)
    part = get_part(write_example(name, tmp_path))  # loaded as a user's STL
    assert part.symmetry.order == order
    R = part.stable_poses[0][0][:3, :3]  # the most probable resting pose
    axis = np.array([0.0, 0.0, 1.0]) if name == "pentprism" else np.array([1.0, 0.0, 0.0])  # the prism's axis
    assert (abs((R @ axis)[2]) > 0.99) == axis_up  # on its end face, or lying on a side face


def test_unknown_shape_names_every_shape():
    with pytest.raises(PartError, match="tribar"):
        example_mesh("dodecahedron")
    assert set(PRISM_SHAPES) == {"pentprism", "hexbar", "tribar"}
