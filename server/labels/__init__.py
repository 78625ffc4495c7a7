"""Labels: good / okay / bad per demo, every change a row (who, when, value); the latest row is the label."""
