"""What several synthesis backends share (DESIGN.md: a backend imports only `ugna` and this
package). Numpy-level helpers only; heavy imports stay inside functions."""
