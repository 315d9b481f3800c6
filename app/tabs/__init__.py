"""The main window's tabs. Each is a ``QWidget`` class with a ``title`` and an
``__init__(self, context: TabContext)`` (:mod:`app.tabs.context`); the window lists them in
tab-bar order (:data:`app.main_window.TABS`)."""
