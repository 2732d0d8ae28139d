"""The scenario figure is read by a person: its legend fits the figure, whatever the runs say."""
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from enuvo_gen.sim import plots
from enuvo_gen.sim.cli import simulate_scenario
from enuvo_gen.sim.simulate import SimOptions


@pytest.mark.parametrize("u_max", [None, 0.05])      # 0.05 A: both runs fall, with the long "fell ..." entries
def test_the_legend_fits_inside_the_figure(runtime_model, monkeypatch, tmp_path, u_max):
    """Every legend entry's box lies inside the figure (a fall's entry, two to a row, was cut at the right edge
    of an 8-inch figure); the title lies above the legend."""
    sc, runs = simulate_scenario(runtime_model, "fig5", SimOptions(u_max=u_max), 0.5, None)
    seen = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: seen.append(fig))
    plots.plot_scenario(runtime_model, sc, runs, tmp_path / "f.png", parameters="the paper's")
    fig, = seen
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    legend, = fig.legends
    for text in legend.get_texts():
        extent = text.get_window_extent(renderer)
        assert box.x0 <= extent.x0 and extent.x1 <= box.x1, text.get_text()
    title = max(fig.texts, key=lambda t: len(t.get_text())).get_window_extent(renderer)
    assert title.y0 >= legend.get_window_extent(renderer).y1 - 1
