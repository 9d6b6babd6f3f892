/* QEMU mps2-an386 (Cortex-M4F): 4 MiB SSRAM1 at 0x0000_0000 stands in for flash, SSRAM2/3 at 0x2000_0000 for
 * RAM. The sizes below are those of a typical STM32F4-class part (1 MiB flash, 192 KiB RAM), so a firmware that
 * would not fit the car fails to link:
 *   0x0000_0000  768 KiB  code and constants
 *   0x000C_0000  256 KiB  model slot (see MODEL_SLOT in src/main.rs; QEMU fills it with -device loader) */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 768K
  RAM   : ORIGIN = 0x20000000, LENGTH = 192K
}
