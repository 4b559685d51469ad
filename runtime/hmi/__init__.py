"""What the operator sees and touches: the terminal status line (:mod:`runtime.hmi.status`)
and the web page with its small HTTP server (:mod:`runtime.hmi.web`). Both read
:meth:`runtime.controller.CellController.snapshot`; the web page's buttons go to the
controller as :class:`drivers.buttons.WebButtons` presses, like any other operator button.
"""
