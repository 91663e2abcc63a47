"""The run report's track planes: classes told apart by colour, with a legend that counts them."""

import numpy as np


def test_track_planes_colour_each_class_and_count_it_in_the_legend():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from liswarm.report.figures import _swarm_planes
    from liswarm.report.planes import CLASS_COLORS

    # frame, track id, x, y, z: two drones, a bird and a clutter track in the last frame
    hyps = np.array([[9, 1, 185, 0, 40], [9, 2, 185, 2, 40], [9, 3, 120, 5, 30], [9, 4, 80, 1, 8],
                     [8, 1, 185, 0, 40]], float)
    labels = np.array(["drone", "drone", "bird", "clutter", "drone"], dtype=object)
    fig, axes = plt.subplots(1, 3)
    _swarm_planes(list(axes), hyps, labels)
    texts = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert texts == ["clutter (1 tracks now)", "bird (1 tracks now)", "drone (2 tracks now)"]
    # the points of each class in its colour: drones never drawn in the clutter grey
    by_label = {c.get_label(): c for c in axes[0].collections if not c.get_label().startswith("_")}
    drone_rgba = by_label["drone (2 tracks now)"].get_facecolor()[0]
    assert np.allclose(drone_rgba[:3], matplotlib.colors.to_rgb(CLASS_COLORS["drone"]))
    plt.close(fig)
