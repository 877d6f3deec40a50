"""The paper's controller (section 4.3 of [Trevisani 2003]), working in encoder sectors."""
