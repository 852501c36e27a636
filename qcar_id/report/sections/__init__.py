"""The report's sections, one module each: ``compute_*`` returns a frozen dataclass of
numbers (``to_dict()`` is the section's part of ``ReportResult.numbers``), ``render_*``
writes it into a :class:`~qcar_id.document.Document` and draws its figures."""
