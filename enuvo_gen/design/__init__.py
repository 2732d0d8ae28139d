"""The controller design for the firmware (beyond the paper): gains, observer, bound, verdict, report."""
