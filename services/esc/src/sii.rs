//! The SII EEPROM image (ETG.1000.6 / ETG.2010): words, the identity area, and the categories.
