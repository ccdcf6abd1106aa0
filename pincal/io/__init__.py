"""Foundation: text and CSV files in, a command's outputs out.

Reading (UTF-8 with or without a BOM, any line ends, CSV rows with their line numbers) and
writing every output of a command as one transaction.
"""
