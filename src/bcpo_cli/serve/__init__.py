"""``bcpo serve``: a live, read-only web view of the result store (app.py) built on the reports'
own aggregation (views.py)."""
